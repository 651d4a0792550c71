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
