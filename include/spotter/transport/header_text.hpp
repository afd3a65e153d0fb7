#pragma once
// The text rules of HTTP header fields that spotter's client and server share (RFC 9110 5.1, 5.6.3).
#include <cctype>
#include <string>
#include <string_view>

namespace spotter::transport {

/// A header name in ASCII lower case (names are case-insensitive).
inline std::string ascii_lower(std::string_view s) {
  std::string out(s);
  for (auto& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

/// A field value without its leading and trailing optional whitespace (SP, HTAB).
constexpr std::string_view trim_ows(std::string_view s) noexcept {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

}  // namespace spotter::transport
