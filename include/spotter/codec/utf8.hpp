#pragma once
// UTF-8 for text that leaves the process (traces, judge requests, terminals): checking it, cutting it on a
// character boundary, and making an excerpt of untrusted text safe to print.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace spotter {

/// The length of the well-formed UTF-8 sequence at the start of `s` (RFC 3629: no overlongs, no surrogates,
/// at most U+10FFFF), or 0 if it is not one.
constexpr std::size_t utf8_sequence_length(std::string_view s) noexcept {
  if (s.empty()) return 0;
  const auto byte = [&](std::size_t i) { return static_cast<std::uint8_t>(s[i]); };
  const std::uint8_t b0 = byte(0);
  if (b0 < 0x80) return 1;
  std::size_t n = 0;
  std::uint8_t lo = 0x80, hi = 0xBF;  // the allowed range of the second byte
  if (b0 >= 0xC2 && b0 <= 0xDF) {
    n = 2;
  } else if (b0 >= 0xE0 && b0 <= 0xEF) {
    n = 3;
    if (b0 == 0xE0) lo = 0xA0;
    if (b0 == 0xED) hi = 0x9F;  // no UTF-16 surrogates
  } else if (b0 >= 0xF0 && b0 <= 0xF4) {
    n = 4;
    if (b0 == 0xF0) lo = 0x90;
    if (b0 == 0xF4) hi = 0x8F;
  } else {
    return 0;
  }
  if (s.size() < n || byte(1) < lo || byte(1) > hi) return 0;
  for (std::size_t i = 2; i < n; ++i)
    if (byte(i) < 0x80 || byte(i) > 0xBF) return 0;
  return n;
}

/// The offset of the first byte that does not start a well-formed UTF-8 sequence, or npos.
constexpr std::size_t first_invalid_utf8(std::string_view s) noexcept {
  for (std::size_t i = 0; i < s.size();) {
    const std::size_t n = utf8_sequence_length(s.substr(i));
    if (n == 0) return i;
    i += n;
  }
  return std::string_view::npos;
}

constexpr bool valid_utf8(std::string_view s) noexcept { return first_invalid_utf8(s) == std::string_view::npos; }

/// Untrusted text made safe to print and to send on: at most `max_bytes` of it, cut on a character boundary
/// ("..." marks a cut), control characters written as \uXXXX escapes and bytes that are not UTF-8 as \xNN.
inline std::string printable_excerpt(std::string_view s, std::size_t max_bytes = 200) {
  std::string out;
  std::size_t i = 0;
  while (i < s.size()) {
    const std::size_t n = utf8_sequence_length(s.substr(i));
    std::string piece;
    const auto b = static_cast<std::uint8_t>(s[i]);
    if (n == 0) {
      constexpr char hex[] = "0123456789abcdef";
      piece = {'\\', 'x', hex[b >> 4], hex[b & 15]};
    } else if (n == 1 && (b < 0x20 || b == 0x7F)) {
      constexpr char hex[] = "0123456789abcdef";
      piece = {'\\', 'u', '0', '0', hex[b >> 4], hex[b & 15]};
    } else {
      piece.assign(s.substr(i, n));
    }
    if (out.size() + piece.size() > max_bytes) return out + "...";
    out += piece;
    i += n == 0 ? 1 : n;
  }
  return out;
}

}  // namespace spotter
