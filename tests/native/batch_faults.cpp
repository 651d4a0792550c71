// batch_faults.cpp -- the failure paths of madrl::Batch (common.hpp) on a stand-in world whose
// step can be held or made to fail on demand, so that each case is deterministic:
//   busy     a second thread's calls on a handle in use fail with MADRL_ERR_BUSY and touch
//            nothing; destroy waits for the call in progress; a free handle serves again;
//   broken   an argument error leaves every env as it was; a failure while the envs move marks
//            the handle broken (step, get_state, set_state refused) until a reset succeeds;
//   finite   rewards and returns beyond the float range saturate at +-FLT_MAX.
// Built and run by tests/test_hardening.py (plain), `make sanitize` (ASan + UBSan) and
// `make tsan` (ThreadSanitizer: the claim's acquire/release must order the two threads' calls).
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "common.hpp"

namespace {

struct FakeConfig {
  int32_t num_envs, num_threads;
  uint64_t seed, first_env;  // the runtime fields every kernel config starts with
  float local_ratio;
};
struct FakeStepOut {
  float *obs, *final_obs, *rewards;
  uint8_t *terminated, *truncated;
  float *episode_return, *episode_local_return, *episode_global_return;
  int32_t* episode_length;
};
struct FakeState {
  int32_t steps;
};

// What the test steers from outside the pool threads.
std::atomic<bool> hold_env0{false};     // env 0's step waits while this is set...
std::atomic<bool> env0_waiting{false};  // ...after announcing that it waits here
std::atomic<int> fail_env{-1};          // this env's next step throws
std::atomic<double> huge_reward{0.0};   // when nonzero, every local reward

class FakeWorld : public madrl::BatchWorld {
 public:
  using Config = FakeConfig;
  using StepOut = FakeStepOut;
  struct Inputs {
    const int32_t* actions;
  };
  static void ValidateConfig(const FakeConfig&) {}
  static int NumAgents(const FakeConfig&) { return 2; }
  static int ObsDim(const FakeConfig&) { return 3; }
  static void CheckInputs(const FakeConfig&, const Inputs& in) {
    madrl::RequireNotNull(in.actions, "actions");
  }
  static void CheckStepOut(const FakeStepOut&) {}

  explicit FakeWorld(const FakeConfig&) {}
  void Seed(uint64_t, uint64_t) {}
  void Reset(float* rows) {
    steps_ = 0;
    Observe(rows);
  }
  madrl::StepOutcome Step(const Inputs&, int env, float* rows) {
    if (env == 0)
      while (hold_env0.load()) {
        env0_waiting.store(true);
        std::this_thread::yield();
      }
    if (fail_env.load() == env) {
      fail_env.store(-1);
      throw std::runtime_error("injected failure");
    }
    ++steps_;
    const double r = huge_reward.load();
    local_[0] = local_[1] = r != 0.0 ? r : 1.0;
    Observe(rows);
    madrl::StepOutcome out;
    out.truncated = steps_ >= 3;
    return out;
  }
  const double* local_rewards() const { return local_; }
  double global_reward() const { return local_[0]; }
  void WriteStep(int, const madrl::StepOutcome&, const FakeStepOut&) const {}
  void WriteEpisode(int, const FakeStepOut&) const {}
  void SetState(const FakeState& s, float* rows) {
    madrl::Require(s.steps >= 0, "state.steps must be >= 0");
    steps_ = s.steps;
    Observe(rows);
  }
  int steps() const { return steps_; }

 private:
  void Observe(float* rows) const {
    for (int k = 0; k < 6; ++k) rows[k] = static_cast<float>(steps_);
  }
  int steps_ = 0;
  double local_[2] = {0.0, 0.0};
};

struct FakeHandle : madrl::Batch<FakeWorld> {
  using Batch::Batch;
};

// Entry points written as the kernels' are (pursuit.cpp and the others).
int32_t FakeStep(FakeHandle* h, const int32_t* actions, const FakeStepOut* out) {
  return madrl::Guard("fake_step", [&] {
    madrl::RequireHandle(h);
    const madrl::HandleClaim claim(h->busy());
    h->Step({actions}, out);
  });
}
int32_t FakeReset(FakeHandle* h, float* obs) { return madrl::ResetBatch("fake_reset", h, 0, 0, obs); }
int32_t FakeGetState(const FakeHandle* h, int env, FakeState* s) {
  return madrl::Guard("fake_get_state", [&] {
    madrl::RequireEnvIndex(h, env);
    const madrl::HandleClaim claim(h->busy());
    h->RequireIntact();
    s->steps = h->world(env).steps();
  });
}
int32_t FakeSetState(FakeHandle* h, int env, const FakeState& s, float* obs) {
  return madrl::Guard("fake_set_state", [&] {
    madrl::RequireEnvIndex(h, env);
    const madrl::HandleClaim claim(h->busy());
    h->SetState(env, s, obs);
  });
}

std::string LastError() { return madrl_last_error(); }

int failures = 0;
void Expect(bool ok, const char* what) {
  if (!ok) {
    std::printf("FAILED: %s (last error: %s)\n", what, madrl_last_error());
    ++failures;
  }
}

struct Buffers {
  explicit Buffers(int envs)
      : obs(envs * 6), final_obs(envs * 6), rewards(envs * 2), ret(envs * 2), local(envs * 2),
        global(envs), terminated(envs), truncated(envs), length(envs), actions(envs * 2) {
    out = FakeStepOut{obs.data(),        final_obs.data(), rewards.data(),
                      terminated.data(), truncated.data(), ret.data(),
                      local.data(),      global.data(),    length.data()};
  }
  std::vector<float> obs, final_obs, rewards, ret, local, global;
  std::vector<uint8_t> terminated, truncated;
  std::vector<int32_t> length, actions;
  FakeStepOut out;
};

FakeHandle* NewHandle(int envs, int threads) {
  FakeHandle* h = nullptr;
  const FakeConfig c{envs, threads, 0, 0, 1.0f};
  Expect(madrl::CreateBatch("fake_create", &c, &h) == MADRL_OK && h != nullptr, "create");
  return h;
}

void TestBusy(int threads) {
  FakeHandle* h = NewHandle(4, threads);
  Buffers b(4);
  hold_env0.store(true);
  env0_waiting.store(false);
  int32_t first = -1;
  std::thread stepper([&] { first = FakeStep(h, b.actions.data(), &b.out); });
  while (!env0_waiting.load()) std::this_thread::yield();
  // The handle is claimed by `stepper`: every call from here fails at once, touching nothing.
  Buffers other(4);
  FakeState s{};
  Expect(FakeStep(h, other.actions.data(), &other.out) == MADRL_ERR_BUSY, "busy step");
  Expect(LastError().find("in use by another thread") != std::string::npos, "busy message");
  Expect(FakeReset(h, other.obs.data()) == MADRL_ERR_BUSY, "busy reset");
  Expect(FakeGetState(h, 1, &s) == MADRL_ERR_BUSY, "busy get_state");
  Expect(FakeSetState(h, 1, FakeState{0}, other.obs.data()) == MADRL_ERR_BUSY, "busy set_state");
  hold_env0.store(false);
  stepper.join();
  Expect(first == MADRL_OK, "the claimed call completes");
  // Free again: this thread's calls are served, and see the first call's writes.
  Expect(FakeGetState(h, 3, &s) == MADRL_OK && s.steps == 1, "get_state after the step");
  Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_OK, "step after release");
  // destroy waits for a call in progress, then frees the handle.
  hold_env0.store(true);
  env0_waiting.store(false);
  std::thread held([&] { first = FakeStep(h, b.actions.data(), &b.out); });
  while (!env0_waiting.load()) std::this_thread::yield();
  std::atomic<bool> destroyed{false};
  std::thread destroyer([&] {
    madrl::DestroyBatch(h);
    destroyed.store(true);
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  Expect(!destroyed.load(), "destroy waits for the call in progress");
  hold_env0.store(false);
  held.join();
  destroyer.join();
  Expect(first == MADRL_OK && destroyed.load(), "destroy after the call returned");
}

void TestBroken(int threads) {
  FakeHandle* h = NewHandle(4, threads);
  Buffers b(4);
  FakeState s{};
  // An argument error: checked before any env moves, nothing changes.
  Expect(FakeStep(h, nullptr, &b.out) == MADRL_ERR_ARG, "null actions refused");
  Expect(FakeGetState(h, 0, &s) == MADRL_OK && s.steps == 0, "argument error moved nothing");
  Expect(FakeSetState(h, 0, FakeState{-1}, b.obs.data()) == MADRL_ERR_ARG, "bad state refused");
  Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_OK, "steps after argument errors");
  // A failure while the envs move: env 2 throws, the others may have stepped.
  fail_env.store(2);
  Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_ERR_INTERNAL, "injected failure");
  Expect(LastError().find("injected failure") != std::string::npos, "failure message");
  Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_ERR_STATE, "broken: step refused");
  Expect(LastError().find("failed part-way (injected failure)") != std::string::npos &&
             LastError().find("reset first") != std::string::npos,
         "broken message");
  Expect(FakeGetState(h, 0, &s) == MADRL_ERR_STATE, "broken: get_state refused");
  Expect(FakeSetState(h, 0, FakeState{0}, b.obs.data()) == MADRL_ERR_STATE,
         "broken: set_state refused");
  // A reset clears it.
  Expect(FakeReset(h, b.obs.data()) == MADRL_OK, "reset");
  for (int e = 0; e < 4; ++e)
    Expect(FakeGetState(h, e, &s) == MADRL_OK && s.steps == 0, "every env restarted");
  Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_OK, "steps after the reset");
  madrl::DestroyBatch(h);
}

void TestFinite() {
  FakeHandle* h = NewHandle(2, 1);
  Buffers b(2);
  huge_reward.store(1e300);
  for (int t = 0; t < 3; ++t)  // the third step ends the episodes: returns are written
    Expect(FakeStep(h, b.actions.data(), &b.out) == MADRL_OK, "huge reward step");
  huge_reward.store(0.0);
  const float fmax = std::numeric_limits<float>::max();
  for (float v : b.rewards) Expect(v == fmax, "reward saturates at FLT_MAX");
  for (float v : b.ret) Expect(v == fmax, "return saturates");
  for (float v : b.global) Expect(v == fmax, "global return saturates");
  madrl::DestroyBatch(h);
}

}  // namespace

int main() {
  for (int threads : {1, 3}) {
    TestBusy(threads);
    TestBroken(threads);
  }
  TestFinite();
  madrl::DestroyBatch<FakeHandle>(nullptr);  // safe on NULL
  if (failures) return 1;
  std::puts("batch faults: ok");
  return 0;
}
