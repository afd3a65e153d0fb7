#pragma once
// This process's resident memory, for tests of a limit at its peak: Linux's VmRSS and VmHWM (the peak since
// reset_peak(), which writes 5 to /proc/self/clear_refs). Under a sanitizer its own memory counts too: measure in
// the plain build.
#include <malloc.h>

#include <fstream>
#include <string>
#include <string_view>

namespace spotter::test {

/// A field of /proc/self/status in KiB ("VmRSS:", "VmHWM:"), or -1.
inline long status_kib(std::string_view field) {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);)
    if (line.rfind(field, 0) == 0) return std::stol(line.substr(field.size() + 1));
  return -1;
}

/// Resets the peak. glibc's mmap threshold is pinned first (at its 128 KiB default): otherwise it rises with every
/// large block freed, and blocks freed by earlier tests stay resident in the heap, counted as this call's peak.
inline bool reset_peak() {
  ::mallopt(M_MMAP_THRESHOLD, 128 * 1024);
  ::malloc_trim(0);
  return static_cast<bool>(std::ofstream("/proc/self/clear_refs") << "5");
}

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
inline constexpr bool peak_memory_measurable = false;  // the sanitizers' quarantine and shadow are not the client's
#else
inline constexpr bool peak_memory_measurable = true;
#endif

}  // namespace spotter::test
