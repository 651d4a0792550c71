// common.hpp -- helpers shared by every kernel: per-env RNG, error status plumbing, a small
// deterministic worker pool, and Batch, the batch machinery every kernel's ABI wraps (create,
// reset, the step loop over envs, same-step autoreset, reward mixing and episode statistics).
// Nothing here is exported; the ABI lives in madrl.h.
#ifndef MADRL_COMMON_HPP_
#define MADRL_COMMON_HPP_

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <cstring>
#include <exception>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <new>
#include <stdexcept>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "madrl.h"

// Marks an ABI entry point: the build hides every other symbol (-fvisibility=hidden).
#define MADRL_EXPORT extern "C" __attribute__((visibility("default")))

namespace madrl {

// ------------------------------------------------------------------------------- errors ---

// An error that maps to a status code; thrown inside a kernel, caught by Guard() at the ABI.
class Error : public std::runtime_error {
 public:
  Error(int32_t status, const std::string& message)
      : std::runtime_error(message), status_(status) {}
  int32_t status() const { return status_; }

 private:
  int32_t status_;
};

// The literal overload builds no std::string unless the check fails: Require runs once per
// action value in the step functions, where a heap allocation per call would cost more than
// stepping a simple task.
inline void Require(bool ok, const char* message) {
  if (!ok) throw Error(MADRL_ERR_ARG, message);
}
inline void Require(bool ok, const std::string& message) {
  if (!ok) throw Error(MADRL_ERR_ARG, message);
}

// Checks one pointer argument; the message names it.
inline void RequireNotNull(const void* p, const char* name) {
  if (p == nullptr) throw Error(MADRL_ERR_ARG, std::string(name) + " must not be NULL");
}

// Checks the handle of an ABI call before anything reads through it.
template <typename Handle>
void RequireHandle(const Handle* env) {
  Require(env != nullptr, "env handle is NULL");
}

// Checks a handle and an env index of the calls that address one env of a batch.
template <typename Handle>
void RequireEnvIndex(const Handle* env, int32_t env_index) {
  RequireHandle(env);
  Require(0 <= env_index && env_index < env->num_envs(), "env_index out of range");
}

// Per-thread message of the last failing call, so concurrent handles never race on it.
void SetLastError(const std::string& message);

// A handle's claim for one ABI call (madrl.h, "Threading"): the flag is taken on construction
// and released on destruction.  A call that finds it taken fails with MADRL_ERR_BUSY before
// reading anything else of the handle, so a second thread never touches a handle in use; the
// acquire/release pair orders one call's writes before the next call's reads.
class HandleClaim {
 public:
  explicit HandleClaim(std::atomic<bool>& busy) : busy_(busy) {
    if (busy_.exchange(true, std::memory_order_acquire))
      throw Error(MADRL_ERR_BUSY,
                  "the env handle is in use by another thread's call (one handle serves one call "
                  "at a time; give each thread its own env)");
  }
  ~HandleClaim() { busy_.store(false, std::memory_order_release); }
  HandleClaim(const HandleClaim&) = delete;
  HandleClaim& operator=(const HandleClaim&) = delete;

 private:
  std::atomic<bool>& busy_;
};

// ------------------------------------------------------------------------ float outputs ---

constexpr double kFloatMax = std::numeric_limits<float>::max();

// A double stored into a float32 output: values beyond the float range saturate at +-FLT_MAX
// instead of becoming infinite (rewards and returns are computed in double, madrl.h).
inline float SaturateToFloat(double value) {
  return static_cast<float>(std::clamp(value, -kFloatMax, kFloatMax));
}

// Whether a double converts to a finite float32 (config and state checks).
inline bool FitsFloat(double value) { return std::isfinite(value) && std::fabs(value) <= kFloatMax; }

// Runs `body` and converts every exception into a status plus last-error message.  Every ABI
// entry point wraps its body in this: an exception that reached cffi would abort Python.
template <typename Body>
int32_t Guard(const char* where, Body&& body) noexcept {
  try {
    body();
    return MADRL_OK;
  } catch (const Error& e) {
    SetLastError(std::string(where) + ": " + e.what());
    return e.status();
  } catch (const std::bad_alloc&) {
    SetLastError(std::string(where) + ": out of memory");
    return MADRL_ERR_ALLOC;
  } catch (const std::exception& e) {
    SetLastError(std::string(where) + ": internal error: " + e.what());
    return MADRL_ERR_INTERNAL;
  } catch (...) {
    SetLastError(std::string(where) + ": unknown internal error");
    return MADRL_ERR_INTERNAL;
  }
}

// ---------------------------------------------------------------------------------- RNG ---

inline uint64_t SplitMix64(uint64_t* state) {
  uint64_t z = (*state += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

// xoshiro256** seeded through splitmix64 from (seed, env index): every env has an independent,
// reproducible stream that does not depend on how many envs exist or which thread steps it.
class Rng {
 public:
  Rng() { Seed(0, 0); }
  void Seed(uint64_t seed, uint64_t env_index) {
    uint64_t sm = seed ^ (0xD1B54A32D192ED03ULL * (env_index + 1));
    SplitMix64(&sm);  // decorrelate nearby (seed, index) pairs before filling the state
    for (uint64_t& word : s_) word = SplitMix64(&sm);
  }
  uint64_t Next() {
    const uint64_t result = Rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = Rotl(s_[3], 45);
    return result;
  }
  // Uniform integer in [0, n) without modulo bias (Lemire's multiply-and-reject).
  uint32_t Below(uint32_t n) {
    uint64_t m = static_cast<uint64_t>(static_cast<uint32_t>(Next() >> 32)) * n;
    uint32_t low = static_cast<uint32_t>(m);
    if (low < n) {
      const uint32_t threshold = static_cast<uint32_t>(-n) % n;
      while (low < threshold) {
        m = static_cast<uint64_t>(static_cast<uint32_t>(Next() >> 32)) * n;
        low = static_cast<uint32_t>(m);
      }
    }
    return static_cast<uint32_t>(m >> 32);
  }
  // Uniform double in [0, 1) with 53 random bits.
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }

 private:
  static uint64_t Rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
};

// ------------------------------------------------------------------------- worker pool ---

inline void CpuRelax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

// Splits [0, n) into one contiguous chunk per thread and runs them; the caller's thread takes
// chunk 0.  Each item must touch only its own state, so results never depend on the split.
// Workers and the caller spin briefly before blocking: a step of a small batch takes tens of
// microseconds, about what a futex wake-up costs.
class WorkerPool {
 public:
  explicit WorkerPool(int num_threads) {
    for (int t = 1; t < num_threads; ++t) workers_.emplace_back([this, t] { Loop(t); });
  }
  ~WorkerPool() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stopping_ = true;
      generation_.fetch_add(1, std::memory_order_release);
    }
    wake_.notify_all();
    for (std::thread& w : workers_) w.join();
  }
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  int num_threads() const { return static_cast<int>(workers_.size()) + 1; }

  // Runs body(begin, end) over chunks of [0, n).  The first exception thrown by any chunk is
  // rethrown here after all chunks finish.
  void Run(int n, const std::function<void(int, int)>& body) {
    if (workers_.empty() || n < 2) {
      body(0, n);
      return;
    }
    body_ = &body;
    n_items_ = n;
    error_ = nullptr;
    pending_.store(static_cast<int>(workers_.size()), std::memory_order_relaxed);
    {
      // Under the lock, so that a worker about to sleep cannot miss the new generation.
      std::lock_guard<std::mutex> lock(mutex_);
      generation_.fetch_add(1, std::memory_order_release);
    }
    wake_.notify_all();
    RunChunk(0);
    for (int s = 0; s < kSpins && pending_.load(std::memory_order_acquire) != 0; ++s) CpuRelax();
    if (pending_.load(std::memory_order_acquire) != 0) {
      std::unique_lock<std::mutex> lock(mutex_);
      done_.wait(lock, [this] { return pending_.load(std::memory_order_acquire) == 0; });
    }
    body_ = nullptr;
    if (error_) std::rethrow_exception(error_);
  }

 private:
  static constexpr int kSpins = 20000;  // about 100 microseconds of pause instructions

  void RunChunk(int t) {
    const int threads = num_threads();
    const int begin = static_cast<int>(static_cast<int64_t>(n_items_) * t / threads);
    const int end = static_cast<int>(static_cast<int64_t>(n_items_) * (t + 1) / threads);
    try {
      if (begin < end) (*body_)(begin, end);
    } catch (...) {
      std::lock_guard<std::mutex> lock(mutex_);
      if (!error_) error_ = std::current_exception();
    }
  }

  uint64_t WaitForGeneration(uint64_t seen) {
    for (int s = 0; s < kSpins; ++s) {
      const uint64_t g = generation_.load(std::memory_order_acquire);
      if (g != seen) return g;
      CpuRelax();
    }
    std::unique_lock<std::mutex> lock(mutex_);
    wake_.wait(lock, [&] { return generation_.load(std::memory_order_acquire) != seen; });
    return generation_.load(std::memory_order_acquire);
  }

  void Loop(int t) {
    uint64_t seen = 0;
    for (;;) {
      seen = WaitForGeneration(seen);
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (stopping_) return;
      }
      RunChunk(t);
      if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
        std::lock_guard<std::mutex> lock(mutex_);
        done_.notify_one();
      }
    }
  }

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
  const std::function<void(int, int)>* body_ = nullptr;
  int n_items_ = 0;
  std::atomic<int> pending_{0};
  std::atomic<uint64_t> generation_{0};
  bool stopping_ = false;
  std::exception_ptr error_;
};

// ------------------------------------------------------------------------------ batches ---

// Checks one field of a step's output struct; the message names it.
inline void RequireOutput(const void* p, const char* field) {
  if (p == nullptr)
    throw Error(MADRL_ERR_ARG, std::string("output buffer out->") + field + " is NULL");
}

// What a world's Step reports; each task's outcome type derives from it and adds the task's
// per-step counters (captures, catches, falls), which the world's WriteStep writes out.
struct StepOutcome {
  bool terminated = false;
  bool truncated = false;
};

// Base of every world type: the defaults of the optional parts of the World interface (see
// Batch).  A world redefines what it needs; Batch is instantiated with the concrete type, so the
// redefinition is found without virtual calls.
class BatchWorld {
 public:
  // Per-handle data shared read-only by a batch's worlds (a base map, ray tables), built from
  // the config and create's extra arguments.  Worlds without any are built from the config only.
  struct NoShared {
    template <typename Config, typename... Extra>
    explicit NoShared(const Config&, Extra...) {}
  };
  using Shared = NoShared;

  // Bracket one env's share of a step, its autoreset included (profiling timers).
  void BeginEnvStep() {}
  void EndEnvStep() {}
};

// Statistics of one env's running episode that every task reports (DESIGN section 3): per agent
// the return of the mixed and of the local rewards, the team return and the length.
struct EpisodeStats {
  explicit EpisodeStats(int n_agents) : mixed(n_agents, 0.0), local(n_agents, 0.0) {}
  void Clear() {
    std::fill(mixed.begin(), mixed.end(), 0.0);
    std::fill(local.begin(), local.end(), 0.0);
    global = 0.0;
    length = 0;
  }
  std::vector<double> mixed, local;
  double global = 0.0;
  int32_t length = 0;
};

// The batch of one handle: its config, one World per env, the episode statistics and the worker
// pool, with create, reset and the step loop written once for every task.  A task's handle
// (MadrlPursuit, ...) derives from Batch<ItsWorld>, and its ABI functions are thin wrappers.
//
// World is one env of the task, with this interface:
//   types     Config, StepOut (the madrl.h structs), Inputs (the step's input pointers),
//             Shared (optional, see BatchWorld)
//   static    ValidateConfig(const Config&, extra...)   task checks of create's arguments
//             NumAgents(const Config&), ObsDim(const Config&)
//             CheckInputs(const Config&, const Inputs&)  pointers and values, whole batch
//             CheckStepOut(const StepOut&)              the task's own output fields
//   built     World(const Config&, const Shared&), or World(const Config&) without Shared
//   members   Seed(seed, env_index)
//             Reset(rows)                  starts an episode, writes its first observation
//             Step(inputs, env, rows)      one step of env `env` (which slices the inputs);
//                                          writes the observation, returns a StepOutcome
//             local_rewards(), global_reward()   the last step's rewards (double)
//             WriteStep(env, outcome, out)       the task's per-step counters
//             WriteEpisode(env, out)             the task's episode counters
//             BeginEnvStep(), EndEnvStep()       optional (BatchWorld)
//             SetState(state, rows)              only for Batch::SetState (get_state reads
//                                                world(e) directly)
// Reset and Step write the observation themselves because a task may observe in the middle of
// its step (Waterworld senses before respawning what was caught).  The common StepOut fields
// (obs, final_obs, rewards, terminated, truncated, episode_return, episode_local_return,
// episode_global_return, episode_length) are written here.
template <typename World>
class Batch {
 public:
  using WorldType = World;
  using Config = typename World::Config;
  using Inputs = typename World::Inputs;
  using StepOut = typename World::StepOut;
  using Shared = typename World::Shared;

  // `config` has passed ValidateBatchConfig and World::ValidateConfig.  Every env is seeded from
  // (config.seed, config.first_env + index) and starts its first episode (create() has no obs
  // buffer: the first observation is dropped).
  template <typename... Extra>
  explicit Batch(const Config& config, Extra... extra)
      : cfg_(config),
        n_agents_(World::NumAgents(cfg_)),
        obs_dim_(World::ObsDim(cfg_)),
        shared_(cfg_, extra...),
        pool_(std::min(cfg_.num_threads, cfg_.num_envs)) {
    worlds_.reserve(cfg_.num_envs);
    stats_.reserve(cfg_.num_envs);
    for (int e = 0; e < cfg_.num_envs; ++e) {
      AddWorld();
      stats_.emplace_back(n_agents_);
    }
    std::vector<float> scratch(RowFloats(1));
    for (int e = 0; e < cfg_.num_envs; ++e) {
      world(e).Seed(cfg_.seed, cfg_.first_env + static_cast<uint64_t>(e));
      world(e).Reset(scratch.data());
    }
  }
  Batch(const Batch&) = delete;
  Batch& operator=(const Batch&) = delete;

  const Config& cfg() const { return cfg_; }
  int num_envs() const { return cfg_.num_envs; }
  int n_agents() const { return n_agents_; }
  int obs_dim() const { return obs_dim_; }
  World& world(int env) { return Deref(worlds_[env]); }
  const World& world(int env) const { return Deref(worlds_[env]); }

  // Env `env`'s rows of a [num_envs * n_agents, obs_dim] buffer.
  float* Rows(float* obs, int env) const { return obs + RowFloats(env); }

  // The flag that HandleClaim takes for each ABI call on this handle (get_state's handle is
  // const, hence mutable).
  std::atomic<bool>& busy() const { return busy_; }

  // Waits for a call in progress on another thread to return, then keeps the handle claimed
  // for good: destroy's first step, so that a handle is never freed under a running call.
  void ClaimForDestruction() const {
    while (busy_.exchange(true, std::memory_order_acquire)) std::this_thread::yield();
  }

  // Refuses a handle whose envs an earlier failure left part-way (see Step).
  void RequireIntact() const {
    if (!broken_.empty())
      throw Error(MADRL_ERR_STATE, "an earlier step or reset failed part-way (" + broken_ +
                                       "), leaving the envs in an unspecified state: reset first");
  }

  // Starts a new episode in every env and writes obs; reseed re-seeds env e from
  // (seed, first_env + e).
  // The only way back from a failure part-way (RequireIntact): a complete reset clears it.
  void Reset(bool reseed, uint64_t seed, float* obs) {
    RequireNotNull(obs, "obs");
    Moving([&] {
      pool_.Run(num_envs(), [&](int begin, int end) {
        for (int e = begin; e < end; ++e) {
          if (reseed) world(e).Seed(seed, cfg_.first_env + static_cast<uint64_t>(e));
          StartEpisode(e, Rows(obs, e));
        }
      });
    });
  }

  // One step of every env with same-step autoreset.  Everything is checked before any env
  // moves, so an argument error leaves every env as it was; an error while they move (out of
  // memory, an internal error) marks the handle as broken until the next reset.
  void Step(const Inputs& inputs, const StepOut* out) {
    RequireIntact();
    RequireNotNull(out, "out");
    CheckStepOut(*out);
    World::CheckInputs(cfg_, inputs);
    Moving([&] {
      pool_.Run(num_envs(), [&](int begin, int end) {
        for (int e = begin; e < end; ++e) StepEnv(e, inputs, *out);
      });
    });
  }

  // Replaces env `env`'s state (World::SetState validates it before changing anything, so a
  // rejected state leaves the env intact), zeroes its episode statistics and writes its rows
  // of obs.
  template <typename State>
  void SetState(int env, const State& state, float* obs) {
    RequireIntact();
    RequireNotNull(obs, "obs");
    world(env).SetState(state, Rows(obs, env));
    stats_[env].Clear();
  }

 private:
  // Worlds sit side by side in one array, never moved (it is reserved up front) but only possible
  // for movable types; the others (Multi-Walker's: Box2D keeps its address) each get their own
  // allocation.
  static constexpr bool kInline = std::is_move_constructible_v<World>;
  using Slot = std::conditional_t<kInline, World, std::unique_ptr<World>>;

  template <typename S>
  static auto& Deref(S& slot) {
    if constexpr (kInline)
      return slot;
    else
      return *slot;
  }

  void AddWorld() {
    if constexpr (std::is_same_v<Shared, BatchWorld::NoShared>)
      Emplace(cfg_);
    else
      Emplace(cfg_, shared_);
  }
  template <typename... Args>
  void Emplace(const Args&... args) {
    if constexpr (kInline)
      worlds_.emplace_back(args...);
    else
      worlds_.push_back(std::make_unique<World>(args...));
  }

  size_t RowFloats(int envs) const { return static_cast<size_t>(envs) * n_agents_ * obs_dim_; }

  // Runs `move`, which advances or restarts envs: a failure inside it leaves them part-way, so
  // the handle is marked broken (RequireIntact) with the failure's message; success clears it.
  template <typename Move>
  void Moving(Move&& move) {
    try {
      move();
    } catch (const std::exception& e) {
      broken_ = e.what();
      throw;
    } catch (...) {
      broken_ = "unknown error";
      throw;
    }
    broken_.clear();
  }

  static void CheckStepOut(const StepOut& out) {
    RequireOutput(out.obs, "obs");
    RequireOutput(out.final_obs, "final_obs");
    RequireOutput(out.rewards, "rewards");
    RequireOutput(out.terminated, "terminated");
    RequireOutput(out.truncated, "truncated");
    RequireOutput(out.episode_return, "episode_return");
    RequireOutput(out.episode_local_return, "episode_local_return");
    RequireOutput(out.episode_global_return, "episode_global_return");
    RequireOutput(out.episode_length, "episode_length");
    World::CheckStepOut(out);
  }

  void StartEpisode(int env, float* rows) {
    world(env).Reset(rows);
    stats_[env].Clear();
  }

  // One env's share of a step: physics and observation, rewards, flags and counters, and at the
  // episode's end its final observation, statistics and the next episode's first observation.
  void StepEnv(int env, const Inputs& inputs, const StepOut& out) {
    World& world = this->world(env);
    world.BeginEnvStep();
    float* rows = Rows(out.obs, env);
    const auto outcome = world.Step(inputs, env, rows);
    MixRewards(world, &stats_[env], out.rewards + static_cast<size_t>(env) * n_agents_);
    out.terminated[env] = outcome.terminated;
    out.truncated[env] = outcome.truncated;
    world.WriteStep(env, outcome, out);
    if (outcome.terminated || outcome.truncated) {
      std::memcpy(Rows(out.final_obs, env), rows, sizeof(float) * RowFloats(1));
      WriteEpisode(env, out);
      StartEpisode(env, rows);
    }
    world.EndEnvStep();
  }

  // rewards[i] = local_ratio * local[i] + (1 - local_ratio) * global, in double until the store;
  // the episode returns add the same values.
  void MixRewards(const World& world, EpisodeStats* stats, float* rewards) const {
    const double ratio = cfg_.local_ratio;
    const double* local = world.local_rewards();
    const double global = world.global_reward();
    for (int i = 0; i < n_agents_; ++i) {
      const double mixed = ratio * local[i] + (1.0 - ratio) * global;
      rewards[i] = SaturateToFloat(mixed);
      stats->mixed[i] += mixed;
      stats->local[i] += local[i];
    }
    stats->global += global;
    ++stats->length;
  }

  void WriteEpisode(int env, const StepOut& out) const {
    const EpisodeStats& s = stats_[env];
    const size_t row = static_cast<size_t>(env) * n_agents_;
    for (int i = 0; i < n_agents_; ++i) {
      out.episode_return[row + i] = SaturateToFloat(s.mixed[i]);
      out.episode_local_return[row + i] = SaturateToFloat(s.local[i]);
    }
    out.episode_global_return[env] = SaturateToFloat(s.global);
    out.episode_length[env] = s.length;
    world(env).WriteEpisode(env, out);
  }

  const Config cfg_;
  const int n_agents_, obs_dim_;
  const Shared shared_;  // before the worlds, which keep references into it
  std::vector<Slot> worlds_;  // reserved at construction: never reallocated
  std::vector<EpisodeStats> stats_;
  WorkerPool pool_;
  mutable std::atomic<bool> busy_{false};  // claimed by the ABI call in progress (HandleClaim)
  std::string broken_;  // message of a failure that left the envs part-way; empty when intact
};

// The config checks every task shares (before the task's World::ValidateConfig).
template <typename Config>
void ValidateBatchConfig(const Config& c) {
  Require(c.num_envs >= 1, "num_envs must be >= 1");
  Require(c.num_threads >= 1 && c.num_threads <= 256, "num_threads must be in [1, 256]");
}

// The whole of every madrl_<task>_create: checks the pointers and the config, then builds the
// handle (a Batch subclass; `extra` are the task's further create arguments).
template <typename Handle, typename... Extra>
int32_t CreateBatch(const char* where, const typename Handle::Config* config, Handle** out,
                    Extra... extra) noexcept {
  return Guard(where, [&] {
    RequireNotNull(out, "out");
    *out = nullptr;
    RequireNotNull(config, "config");
    ValidateBatchConfig(*config);
    Handle::WorldType::ValidateConfig(*config, extra...);
    *out = std::make_unique<Handle>(*config, extra...).release();
  });
}

// The whole of every madrl_<task>_reset.
template <typename Handle>
int32_t ResetBatch(const char* where, Handle* env, int32_t reseed, uint64_t seed,
                   float* obs) noexcept {
  return Guard(where, [&] {
    RequireHandle(env);
    const HandleClaim claim(env->busy());
    env->Reset(reseed != 0, seed, obs);
  });
}

// The whole of every madrl_<task>_destroy: safe on NULL; waits for a call in progress on
// another thread (the caller must not start new ones).
template <typename Handle>
void DestroyBatch(Handle* env) noexcept {
  if (env == nullptr) return;
  env->ClaimForDestruction();
  delete env;
}

}  // namespace madrl

#endif  // MADRL_COMMON_HPP_
