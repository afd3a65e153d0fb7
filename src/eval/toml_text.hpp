#pragma once
// A TOML basic string for the files spotter writes (configs, lessons, exemplars): quotes, backslashes and every
// control character (DEL too) escaped, so that toml++ reads it back.
#include <fmt/format.h>

#include <string>
#include <string_view>

namespace spotter::eval::detail {

inline std::string toml_quoted(std::string_view s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
      out += fmt::format("\\u{:04X}", static_cast<unsigned>(static_cast<unsigned char>(c)));
    } else {
      out += c;
    }
  }
  return out + "\"";
}

}  // namespace spotter::eval::detail
