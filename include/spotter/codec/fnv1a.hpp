#pragma once
// A hash of text that is the same on every build and machine (unlike std::hash): the config and set hashes that
// result files carry, and the home replica of a session.
#include <cstdint>
#include <string_view>

namespace spotter {

/// FNV-1a over the bytes of `text`. Its offset basis is 1469598103934665603, a digit short of FNV's published
/// 14695981039346656037: the hashes already written in result files and manifests depend on it, so it stays.
inline std::uint64_t fnv1a(std::string_view text) noexcept {
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : text) h = (h ^ c) * 1099511628211ull;
  return h;
}

}  // namespace spotter
