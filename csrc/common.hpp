// common.hpp -- helpers shared by every kernel: per-env RNG, error status plumbing, and a small
// deterministic worker pool.  Nothing here is exported; the ABI lives in madrl.h.
#ifndef MADRL_COMMON_HPP_
#define MADRL_COMMON_HPP_

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <mutex>
#include <new>
#include <stdexcept>
#include <string>
#include <thread>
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

// Checks a handle and an env index of the calls that address one env of a batch.
template <typename Handle>
void RequireEnvIndex(const Handle* env, int32_t env_index) {
  Require(env != nullptr, "env handle is NULL");
  Require(0 <= env_index && env_index < env->cfg.num_envs, "env_index out of range");
}

// Per-thread message of the last failing call, so concurrent handles never race on it.
void SetLastError(const std::string& message);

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

}  // namespace madrl

#endif  // MADRL_COMMON_HPP_
