// walker_box2d.cpp -- batched Multi-Walker kernel: the ABI entry points and the batch loop that
// maps rows to WalkerWorld instances (one Box2D world per env, walker_world.cpp).
#include <chrono>
#include <cmath>
#include <cstring>
#include <memory>
#include <vector>

#include "common.hpp"
#include "walker_world.hpp"

namespace madrl {
namespace {

void ValidateConfig(const MadrlMultiwalkerConfig& c) {
  Require(c.num_envs >= 1, "num_envs must be >= 1");
  Require(c.num_threads >= 1 && c.num_threads <= 256, "num_threads must be in [1, 256]");
  Require(c.n_walkers >= 2 && c.n_walkers <= 64, "n_walkers must be in [2, 64]");
  Require(!c.one_hot || c.include_id, "one_hot needs include_id");
  Require(!c.one_hot || c.n_walkers <= kWalkerOneHot, "one_hot allows at most 40 walkers");
  Require(c.terrain_length >= 0 && c.terrain_length <= 100000,
          "terrain_length must be in [0, 100000]");
  Require(WalkerTerrainLength(c) >= 10 * c.n_walkers + 20,
          "terrain_length must be >= 10 * n_walkers + 20 (the walkers must stand on the course)");
  Require(c.max_cycles >= 1, "max_cycles must be >= 1");
  Require(std::isfinite(c.position_noise) && c.position_noise >= 0.0f,
          "position_noise must be finite and >= 0");
  Require(std::isfinite(c.angle_noise) && c.angle_noise >= 0.0f,
          "angle_noise must be finite and >= 0");
  Require(std::isfinite(c.forward_reward) && std::isfinite(c.fall_reward) &&
              std::isfinite(c.drop_reward),
          "rewards must be finite");
  Require(c.local_ratio >= 0.0f && c.local_ratio <= 1.0f, "local_ratio must be in [0, 1]");
}

int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

}  // namespace
}  // namespace madrl

struct MadrlMultiwalker {
  explicit MadrlMultiwalker(const MadrlMultiwalkerConfig& c)
      : cfg(c), obs_dim(madrl::WalkerObsDim(c)), pool(std::min(c.num_threads, c.num_envs)) {
    worlds.reserve(c.num_envs);
    for (int e = 0; e < c.num_envs; ++e)
      worlds.push_back(std::make_unique<madrl::WalkerWorld>(cfg));
  }
  const MadrlMultiwalkerConfig cfg;
  const int obs_dim;
  std::vector<std::unique_ptr<madrl::WalkerWorld>> worlds;  // stable addresses: Box2D keeps them
  madrl::WorkerPool pool;
  int64_t call_ns = 0;
};

namespace {

size_t WalkerRows(const MadrlMultiwalker* env, int e) {
  return static_cast<size_t>(e) * env->cfg.n_walkers * env->obs_dim;
}

// One env's share of a step: physics, outputs, and the same-step autoreset.
void StepEnv(MadrlMultiwalker* env, int e, const float* actions,
             const MadrlMultiwalkerStepOut& out) {
  const MadrlMultiwalkerConfig& c = env->cfg;
  madrl::WalkerWorld& world = *env->worlds[e];
  const int64_t t0 = world.profiling() ? madrl::NowNs() : 0;
  float* rows = out.obs + WalkerRows(env, e);
  const madrl::WalkerOutcome r =
      world.Step(actions + static_cast<size_t>(e) * c.n_walkers * madrl::kWalkerActDim, rows);
  world.WriteRewards(out.rewards + static_cast<size_t>(e) * c.n_walkers);
  out.terminated[e] = r.terminated;
  out.truncated[e] = r.truncated;
  out.falls[e] = r.falls;
  if (r.terminated || r.truncated) {
    std::memcpy(out.final_obs + WalkerRows(env, e), rows,
                sizeof(float) * env->obs_dim * c.n_walkers);
    world.WriteEpisode(e, out);
    world.Reset(rows);
  }
  if (world.profiling()) {
    world.timers().env_ns += madrl::NowNs() - t0;
    ++world.timers().steps;
  }
}

bool StepOutComplete(const MadrlMultiwalkerStepOut* o) {
  return o->obs && o->final_obs && o->rewards && o->terminated && o->truncated && o->falls &&
         o->episode_return && o->episode_local_return && o->episode_global_return &&
         o->episode_length && o->episode_falls && o->episode_dropped && o->episode_finished;
}

}  // namespace

MADRL_EXPORT int32_t madrl_multiwalker_create(const MadrlMultiwalkerConfig* config,
                                              MadrlMultiwalker** out) {
  return madrl::Guard("madrl_multiwalker_create", [&] {
    madrl::Require(config != nullptr && out != nullptr, "config and out must not be NULL");
    *out = nullptr;
    madrl::ValidateConfig(*config);
    auto env = std::make_unique<MadrlMultiwalker>(*config);
    std::vector<float> scratch(static_cast<size_t>(config->n_walkers) * env->obs_dim);
    for (int e = 0; e < config->num_envs; ++e) {
      env->worlds[e]->Seed(config->seed, static_cast<uint64_t>(e));
      env->worlds[e]->Reset(scratch.data());
    }
    *out = env.release();
  });
}

MADRL_EXPORT int32_t madrl_multiwalker_dims(const MadrlMultiwalker* env,
                                            MadrlMultiwalkerDims* out) {
  return madrl::Guard("madrl_multiwalker_dims", [&] {
    madrl::Require(env != nullptr && out != nullptr, "env and out must not be NULL");
    out->num_envs = env->cfg.num_envs;
    out->n_agents = env->cfg.n_walkers;
    out->obs_dim = env->obs_dim;
    out->act_dim = madrl::kWalkerActDim;
    out->n_lidar = madrl::kWalkerLidar;
    out->terrain_length = madrl::WalkerTerrainLength(env->cfg);
  });
}

MADRL_EXPORT int32_t madrl_multiwalker_reset(MadrlMultiwalker* env, int32_t reseed,
                                             uint64_t seed, float* obs) {
  return madrl::Guard("madrl_multiwalker_reset", [&] {
    madrl::Require(env != nullptr && obs != nullptr, "env and obs must not be NULL");
    env->pool.Run(env->cfg.num_envs, [&](int begin, int end) {
      for (int e = begin; e < end; ++e) {
        if (reseed) env->worlds[e]->Seed(seed, static_cast<uint64_t>(e));
        env->worlds[e]->Reset(obs + WalkerRows(env, e));
      }
    });
  });
}

MADRL_EXPORT int32_t madrl_multiwalker_step(MadrlMultiwalker* env, const float* actions,
                                            const MadrlMultiwalkerStepOut* out) {
  return madrl::Guard("madrl_multiwalker_step", [&] {
    madrl::Require(env != nullptr && actions != nullptr && out != nullptr,
                   "env, actions and out must not be NULL");
    madrl::Require(StepOutComplete(out), "every output buffer must be given");
    const int64_t t0 = env->cfg.profile ? madrl::NowNs() : 0;
    const int64_t n_values =
        static_cast<int64_t>(env->cfg.num_envs) * env->cfg.n_walkers * madrl::kWalkerActDim;
    for (int64_t k = 0; k < n_values; ++k)
      madrl::Require(std::isfinite(actions[k]), "actions must be finite");
    env->pool.Run(env->cfg.num_envs, [&](int begin, int end) {
      for (int e = begin; e < end; ++e) StepEnv(env, e, actions, *out);
    });
    if (env->cfg.profile) env->call_ns += madrl::NowNs() - t0;
  });
}

MADRL_EXPORT int32_t madrl_multiwalker_get_state(const MadrlMultiwalker* env, int32_t env_index,
                                                 MadrlMultiwalkerState* state) {
  return madrl::Guard("madrl_multiwalker_get_state", [&] {
    madrl::RequireEnvIndex(env, env_index);
    madrl::Require(state && state->terrain && state->hulls && state->legs && state->package &&
                       state->lidar && state->fallen && state->removed && state->contact,
                   "state and its arrays must not be NULL");
    env->worlds[env_index]->GetState(state);
  });
}

MADRL_EXPORT int32_t madrl_multiwalker_profile(MadrlMultiwalker* env, int32_t clear,
                                               MadrlMultiwalkerProfile* out) {
  return madrl::Guard("madrl_multiwalker_profile", [&] {
    madrl::Require(env != nullptr && out != nullptr, "env and out must not be NULL");
    if (!env->cfg.profile)
      throw madrl::Error(MADRL_ERR_STATE, "the env was created without profile");
    madrl::WalkerTimers sum;
    for (auto& world : env->worlds) {
      const madrl::WalkerTimers& t = world->timers();
      sum.env_ns += t.env_ns;
      sum.physics_ns += t.physics_ns;
      sum.lidar_ns += t.lidar_ns;
      sum.build_ns += t.build_ns;
      sum.steps += t.steps;
      if (clear) world->timers() = madrl::WalkerTimers{};
    }
    out->call_s = env->call_ns * 1e-9;
    out->env_s = sum.env_ns * 1e-9;
    out->physics_s = sum.physics_ns * 1e-9;
    out->lidar_s = sum.lidar_ns * 1e-9;
    out->build_s = sum.build_ns * 1e-9;
    out->env_steps = sum.steps;
    if (clear) env->call_ns = 0;
  });
}

MADRL_EXPORT void madrl_multiwalker_destroy(MadrlMultiwalker* env) { delete env; }
