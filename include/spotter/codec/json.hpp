#pragma once
// JSON replies from outside read into a small document tree (Value), strictly, by simdjson; and the tolerant
// search for the JSON object in a model's free-text reply.
#include <cctype>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <variant>
#include <vector>

#include "spotter/core/error.hpp"

namespace spotter::json {

struct Value;
using Array = std::vector<Value>;
using Object = std::vector<std::pair<std::string, Value>>;  // in document order; duplicate keys are refused

struct Value {
  std::variant<std::nullptr_t, bool, double, std::string, Array, Object> data = nullptr;
  // A number written as an integer (no fraction, no exponent) keeps its exact value too: a double holds integers
  // exactly only up to 2^53, and seeds go to 2^63.
  std::variant<std::monostate, std::int64_t, std::uint64_t> exact;

  bool is_null() const noexcept { return std::holds_alternative<std::nullptr_t>(data); }
  bool is_bool() const noexcept { return std::holds_alternative<bool>(data); }
  bool is_number() const noexcept { return std::holds_alternative<double>(data); }
  bool is_string() const noexcept { return std::holds_alternative<std::string>(data); }
  bool is_array() const noexcept { return std::holds_alternative<Array>(data); }
  bool is_object() const noexcept { return std::holds_alternative<Object>(data); }
  const Array& array() const { return std::get<Array>(data); }
  const Object& object() const { return std::get<Object>(data); }
  const std::string& string() const { return std::get<std::string>(data); }
  double number() const { return std::get<double>(data); }
  bool boolean() const { return std::get<bool>(data); }
  /// The exact value of a number written as an integer that fits; nullopt otherwise (1.0 and 1e3 are not integers).
  std::optional<std::int64_t> int64() const noexcept {
    if (const auto* i = std::get_if<std::int64_t>(&exact)) return *i;
    if (const auto* u = std::get_if<std::uint64_t>(&exact); u && *u <= std::uint64_t(INT64_MAX))
      return static_cast<std::int64_t>(*u);
    return std::nullopt;
  }
  std::optional<std::uint64_t> uint64() const noexcept {
    if (const auto* u = std::get_if<std::uint64_t>(&exact)) return *u;
    if (const auto* i = std::get_if<std::int64_t>(&exact); i && *i >= 0) return static_cast<std::uint64_t>(*i);
    return std::nullopt;
  }

  /// The member `key` of an object, or nullptr.
  const Value* find(std::string_view key) const {
    if (!is_object()) return nullptr;
    for (const auto& [name, value] : object())
      if (name == key) return &value;
    return nullptr;
  }
};

/// JSON type names as a reader of a message expects them.
inline std::string_view type_name(const Value& v) {
  constexpr std::string_view names[] = {"null", "boolean", "number", "string", "array", "object"};
  return names[v.data.index()];
}

struct Limits {
  std::size_t max_bytes = 1 << 20;  // 1 MiB
  int max_depth = 32;
};

/// Parses one complete JSON document (RFC 8259, with simdjson): no comments, no trailing commas, no NaN, valid
/// UTF-8, and — beyond what simdjson checks — no duplicate member names, at most `limits.max_bytes` of text and
/// `limits.max_depth` levels. Errors say where (the byte offset) and what was expected. Compiled in
/// spotter::spotter (src/codec/json.cpp), so simdjson stays out of users' headers.
result<Value> parse(std::string_view text, const Limits& limits = {});

/// Finds the JSON object in a model's reply: the content of the first ```json (or ```) fence if there is one
/// (its language tag skipped, on one line or several), otherwise the first balanced {...} (braces inside strings
/// ignored). Returns the object's text.
inline result<std::string_view> extract_object(std::string_view reply) {
  std::string_view body = reply;
  if (const auto fence = reply.find("```"); fence != std::string_view::npos) {
    std::size_t start = fence + 3;
    while (start < reply.size() &&
           (std::isalnum(static_cast<unsigned char>(reply[start])) || reply[start] == '_' || reply[start] == '-'))
      ++start;  // the language tag, e.g. json
    const auto close = reply.find("```", start);
    if (close == std::string_view::npos) return fail(errc::invalid_reply, "a ``` code fence is never closed");
    body = reply.substr(start, close - start);
  }
  const auto open = body.find('{');
  if (open == std::string_view::npos) return fail(errc::invalid_reply, "the reply contains no JSON object");
  int depth = 0;
  bool in_string = false;
  for (std::size_t i = open; i < body.size(); ++i) {
    const char c = body[i];
    if (in_string) {
      if (c == '\\')
        ++i;
      else if (c == '"')
        in_string = false;
      continue;
    }
    if (c == '"')
      in_string = true;
    else if (c == '{')
      ++depth;
    else if (c == '}' && --depth == 0)
      return body.substr(open, i - open + 1);
  }
  return fail(errc::invalid_reply, "the JSON object in the reply is not closed (truncated reply?)");
}

}  // namespace spotter::json
