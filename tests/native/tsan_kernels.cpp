// ThreadSanitizer driver (`make tsan`): steps 2-thread Pursuit, Waterworld and Multi-Walker
// handles through thousands of steps and autoresets so that any data race in the pool or a
// kernel is reported, then has two threads step one handle at once: each call must either run
// or fail with MADRL_ERR_BUSY, and the handle's claim must order the calls that run (TSan
// reports a race otherwise).  `make sanitize` also runs it under ASan with leak checking
// (Multi-Walker rebuilds its Box2D worlds at every autoreset).
#include <cstdio>
#include <functional>
#include <limits>
#include <thread>
#include <vector>
#include "madrl.h"

// Two threads each complete `calls` steps of one handle (sharing its buffers, as the claim
// allows), retrying a call that finds the handle busy; any other status fails.  So both threads'
// calls run, interleaved, and TSan checks that the claim orders them.  Returns 0 when all is well.
static int TwoThreads(const char* name, const std::function<int32_t()>& step, int calls) {
  int ok[2] = {0, 0}, busy[2] = {0, 0}, other[2] = {0, 0};
  auto run = [&](int t) {
    while (ok[t] < calls && other[t] == 0) {
      const int32_t st = step();
      if (st == MADRL_OK) ++ok[t];
      else if (st == MADRL_ERR_BUSY) ++busy[t], std::this_thread::yield();
      else ++other[t];
    }
  };
  std::thread a(run, 0), b(run, 1);
  a.join();
  b.join();
  std::printf("%s, two threads on one handle: %d + %d ran, %d busy, %d other\n", name, ok[0],
              ok[1], busy[0] + busy[1], other[0] + other[1]);
  return (other[0] + other[1] == 0 && ok[0] == calls && ok[1] == calls) ? 0 : 1;
}

// Waterworld the same way: 2 threads, autoresets every 40 steps; REF's dynamics (v4 = false)
// and waterworld_v4's.
static int RunWaterworld(bool v4) {
  MadrlWaterworldConfig c{};
  c.num_envs = 9; c.num_threads = 2; c.seed = 2; c.n_pursuers = 6; c.n_evaders = 8;
  c.n_poison = 8; c.n_coop = 1; c.n_sensors = 16; c.max_cycles = 40; c.sensor_range = 0.2f;
  c.radius = 0.015f; c.obstacle_radius = 0.2f; c.obstacle_x = 0.5f; c.obstacle_y = 0.5f;
  c.food_reward = 10; c.poison_reward = -1; c.encounter_reward = 0.01f;
  c.control_penalty = -0.5f; c.action_scale = 0.01f; c.evader_speed = 0.01f;
  c.poison_speed = 0.01f; c.local_ratio = 1; c.random_obstacle = 1; c.speed_features = 1;
  c.include_id = 1; c.team_reward_sum = 1; c.reset_advances_one_step = 1;
  if (v4) {
    c.dynamics = 1; c.pursuer_speed = 0.2f; c.action_scale = 0.5f; c.evader_speed = 0.1f;
    c.poison_speed = 0.1f; c.include_id = 0; c.team_reward_sum = 0;
    c.reset_advances_one_step = 0; c.clip_actions = 1; c.v4_touch_separation_capture = 1;
    c.v4_double_last_thrust = 1; c.v4_spawn_in_obstacle = 1; c.v4_fixed_obstacle_body = 1;
  }
  MadrlWaterworld* env = nullptr;
  if (madrl_waterworld_create(&c, &env)) { std::puts(madrl_last_error()); return 1; }
  const int N = 9 * 6; const int D = v4 ? 8 * 16 + 2 : 7 * 16 + 3;
  std::vector<float> obs(N * D), fobs(N * D), rew(N), epr(N), epl(N), epg(9), act(2 * N);
  std::vector<uint8_t> te(9), tr(9); std::vector<int32_t> food(9), poison(9), len(9), ef(9), ep(9);
  std::vector<int32_t> walls(9), obstacle(9);
  MadrlWaterworldStepOut out{obs.data(), fobs.data(), rew.data(), te.data(), tr.data(),
                             food.data(), poison.data(), epr.data(), epl.data(), epg.data(),
                             len.data(), ef.data(), ep.data(), walls.data(), obstacle.data()};
  madrl_waterworld_reset(env, 1, 3, obs.data());
  for (int t = 0; t < 2000; ++t) {
    for (int r = 0; r < 2 * N; ++r) act[r] = ((r * 13 + t * 7) % 21 - 10) / 10.0f;
    if (madrl_waterworld_step(env, act.data(), &out)) { std::puts(madrl_last_error()); return 1; }
  }
  const int shared = TwoThreads(
      v4 ? "waterworld v4" : "waterworld",
      [&] { return madrl_waterworld_step(env, act.data(), &out); }, 100);
  madrl_waterworld_destroy(env);
  return shared;
}

// Multi-Walker: 2 threads over 5 Box2D worlds, falls and max_cycles rebuild worlds often.
static int RunMultiwalker() {
  MadrlMultiwalkerConfig c{};
  c.num_envs = 5; c.num_threads = 2; c.seed = 4; c.n_walkers = 3; c.terrain_length = 200;
  c.max_cycles = 60; c.position_noise = 1e-3f; c.angle_noise = 1e-3f; c.forward_reward = 1;
  c.fall_reward = -10; c.drop_reward = -100; c.local_ratio = 0; c.terminate_on_fall = 1;
  c.remove_on_fall = 1; c.per_walker_collision_groups = 1; c.failure_penalty_on_fall = 1;
  c.repeat_fall_penalty = 1; c.identical_push = 1; c.profile = 1;
  MadrlMultiwalker* env = nullptr;
  if (madrl_multiwalker_create(&c, &env)) { std::puts(madrl_last_error()); return 1; }
  const int N = 5 * 3; const int D = 31;
  std::vector<float> obs(N * D), fobs(N * D), rew(N), epr(N), epl(N), epg(5), act(4 * N);
  std::vector<uint8_t> te(5), tr(5);
  std::vector<int32_t> falls(5), len(5), efalls(5), drop(5), fin(5);
  MadrlMultiwalkerStepOut out{obs.data(), fobs.data(), rew.data(), te.data(), tr.data(),
                              falls.data(), epr.data(), epl.data(), epg.data(), len.data(),
                              efalls.data(), drop.data(), fin.data()};
  madrl_multiwalker_reset(env, 1, 3, obs.data());
  int ended = 0;
  for (int t = 0; t < 600; ++t) {
    for (int r = 0; r < 4 * N; ++r) act[r] = ((r * 13 + t * 7) % 21 - 10) / 10.0f;
    if (madrl_multiwalker_step(env, act.data(), &out)) { std::puts(madrl_last_error()); return 1; }
    for (int e = 0; e < 5; ++e) ended += te[e] || tr[e];
  }
  if (TwoThreads("multiwalker", [&] { return madrl_multiwalker_step(env, act.data(), &out); },
                 30))
    return 1;
  MadrlMultiwalkerProfile prof{};
  madrl_multiwalker_profile(env, 1, &prof);
  std::printf("multiwalker: %d episodes ended, %lld env steps profiled\n", ended,
              static_cast<long long>(prof.env_steps));
  act[3] = std::numeric_limits<float>::quiet_NaN();  // refused with a status
  const int st = madrl_multiwalker_step(env, act.data(), &out);
  madrl_multiwalker_destroy(env);
  return (ended > 5 && st == MADRL_ERR_ARG) ? 0 : 1;
}

int main() {
  if (RunWaterworld(false) != 0 || RunWaterworld(true) != 0) return 1;
  if (RunMultiwalker() != 0) return 1;
  MadrlPursuitConfig c{};
  c.num_envs = 37; c.num_threads = 2; c.seed = 1; c.x_size = 16; c.y_size = 16;
  c.n_pursuers = 8; c.n_evaders = 30; c.obs_range = 7; c.n_catch = 2; c.max_cycles = 50;
  c.map_kind = 0; c.step_order = 0; c.obs_layout = 2; c.spawn_rule = 1;
  c.tag_reward = 0.01f; c.catch_reward = 5; c.local_ratio = 1; c.constraint_window = 1;
  c.obstacle_value = 1; c.layer_norm = 1; c.surround = 1;
  MadrlPursuit* env = nullptr;
  if (madrl_pursuit_create(&c, nullptr, &env)) { std::puts(madrl_last_error()); return 1; }
  const int N = 37 * 8; const int D = 7 * 7 * 3;
  std::vector<float> obs(N * D), fobs(N * D), rew(N), epr(N), epl(N), epg(37);
  std::vector<uint8_t> te(37), tr(37); std::vector<int32_t> cap(37), len(37), ecap(37), act(N);
  MadrlPursuitStepOut out{obs.data(), fobs.data(), rew.data(), te.data(), tr.data(), cap.data(),
                          epr.data(), epl.data(), epg.data(), len.data(), ecap.data()};
  madrl_pursuit_reset(env, 1, 3, obs.data());
  for (int t = 0; t < 3000; ++t) {
    for (int r = 0; r < N; ++r) act[r] = (r * 7 + t) % 5;
    if (madrl_pursuit_step(env, act.data(), nullptr, &out)) { std::puts(madrl_last_error()); return 1; }
  }
  if (TwoThreads("pursuit",
                 [&] { return madrl_pursuit_step(env, act.data(), nullptr, &out); }, 200))
    return 1;
  act[5] = 9;  // an error raised inside the pool path must come back as a status
  int st = madrl_pursuit_step(env, act.data(), nullptr, &out);
  std::printf("bad step status %d: %s\n", st, madrl_last_error());
  madrl_pursuit_destroy(env);
  if (st != MADRL_ERR_ARG) return 1;
  std::puts("ok");
}
