#pragma once
// Reading a text file from a user (a reply, a plan, a config, an episode set) without trusting it: a directory,
// a device, an unreadable path or a file over the size limit is an error naming the path, and no more than the
// limit is ever read (reading /dev/zero stops at the limit).
#include <fmt/format.h>

#include <sys/stat.h>
#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <string>

#include "spotter/codec/utf8.hpp"
#include "spotter/core/error.hpp"

namespace spotter::io {

/// The whole of `path` ("-": standard input), at most `max_bytes` of it.
inline result<std::string> read_text(const std::string& path, std::size_t max_bytes = 1u << 20) {
  std::FILE* file = stdin;
  const std::string name = path == "-" ? "standard input" : printable_excerpt(path, 300);  // never raw to a terminal
  if (path != "-") {
    struct stat info {};
    if (::stat(path.c_str(), &info) != 0)
      return fail(errc::invalid_input, fmt::format("cannot read {}: {}", name, std::strerror(errno)));
    if (S_ISDIR(info.st_mode)) return fail(errc::invalid_input, fmt::format("{} is a directory, not a file", name));
    file = std::fopen(path.c_str(), "rb");
    if (file == nullptr)
      return fail(errc::invalid_input, fmt::format("cannot read {}: {}", name, std::strerror(errno)));
  }
  std::string text;
  char buffer[65536];
  bool too_large = false;
  for (;;) {
    const std::size_t want = std::min(sizeof buffer, max_bytes + 1 - text.size());
    const std::size_t got = std::fread(buffer, 1, want, file);
    text.append(buffer, got);
    if (text.size() > max_bytes) {
      too_large = true;
      break;
    }
    if (got < want) break;
  }
  const bool failed = std::ferror(file) != 0;
  if (file != stdin) std::fclose(file);
  if (too_large) return fail(errc::invalid_input, fmt::format("{} is larger than {} bytes", name, max_bytes));
  if (failed) return fail(errc::invalid_input, fmt::format("cannot read {}", name));
  return text;
}

}  // namespace spotter::io
