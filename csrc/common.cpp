// common.cpp -- the task-independent ABI entry points and the thread-local error message.
#include <string>

#include "common.hpp"

namespace madrl {
namespace {
thread_local std::string last_error;
}  // namespace

void SetLastError(const std::string& message) { last_error = message; }

}  // namespace madrl

MADRL_EXPORT int32_t madrl_abi_version(void) {
  return MADRL_ABI_VERSION;
}

MADRL_EXPORT const char* madrl_last_error(void) {
  return madrl::last_error.c_str();
}

MADRL_EXPORT int32_t madrl_discrete_actions_from_i64(const int64_t* src, int64_t count,
                                                     int32_t n_actions, int32_t* dst) {
  return madrl::Guard("madrl_discrete_actions_from_i64", [&] {
    madrl::Require(count >= 0, "count must be >= 0");
    madrl::Require(n_actions >= 1, "n_actions must be >= 1");
    if (count == 0) return;
    madrl::RequireNotNull(src, "src");
    madrl::RequireNotNull(dst, "dst");
    // Viewed as unsigned, a negative value is huge: one comparison per value, no branch inside.
    uint64_t largest = 0;
    for (int64_t i = 0; i < count; ++i) {
      const uint64_t v = static_cast<uint64_t>(src[i]);
      largest = v > largest ? v : largest;
    }
    madrl::Require(largest < static_cast<uint64_t>(n_actions), "an action is out of range");
    for (int64_t i = 0; i < count; ++i) dst[i] = static_cast<int32_t>(src[i]);
  });
}
