// ThreadSanitizer driver (`make tsan`): steps a 2-thread Pursuit handle through thousands of
// steps and autoresets so that any data race in the worker pool or the kernel is reported.
#include <cstdio>
#include <vector>
#include "madrl.h"
int main() {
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
  act[5] = 9;  // an error raised inside the pool path must come back as a status
  int st = madrl_pursuit_step(env, act.data(), nullptr, &out);
  std::printf("bad step status %d: %s\n", st, madrl_last_error());
  madrl_pursuit_destroy(env);
  if (st != MADRL_ERR_ARG) return 1;
  std::puts("ok");
}
