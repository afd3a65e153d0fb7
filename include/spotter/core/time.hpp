#pragma once
// Time in spotter: durations since a clock's epoch, in nanoseconds (virtual or real).
#include <chrono>
#include <cstdint>

namespace spotter {

using duration = std::chrono::nanoseconds;
using std::chrono::milliseconds;
using std::chrono::seconds;

constexpr double to_seconds(duration d) noexcept { return std::chrono::duration<double>(d).count(); }
constexpr duration from_seconds(double s) noexcept {
  return std::chrono::round<duration>(std::chrono::duration<double>(s));  // 0.6 s is 600'000'000 ns, not 1 ns less
}
/// Robot time of `steps` control steps at `rate_hz` (a chunk lasts its steps / control rate).
constexpr duration steps_to_duration(std::int64_t steps, double rate_hz) noexcept {
  return from_seconds(static_cast<double>(steps) / rate_hz);
}

}  // namespace spotter
