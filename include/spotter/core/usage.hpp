#pragma once
// Token accounting of model calls (the reference code recorded none).
#include <cstdint>

namespace spotter {

struct Usage {
  std::int64_t input_tokens = 0;
  std::int64_t output_tokens = 0;
  std::int64_t cached_tokens = 0;     // prompt tokens served from a prefix cache, when the server reports it
  std::int64_t reasoning_tokens = 0;  // part of output_tokens, when the server reports it

  std::int64_t total() const noexcept { return input_tokens + output_tokens; }
  Usage& operator+=(const Usage& other) noexcept {
    input_tokens += other.input_tokens;
    output_tokens += other.output_tokens;
    cached_tokens += other.cached_tokens;
    reasoning_tokens += other.reasoning_tokens;
    return *this;
  }
  friend bool operator==(const Usage&, const Usage&) = default;
};

}  // namespace spotter
