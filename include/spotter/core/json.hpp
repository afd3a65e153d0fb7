#pragma once
// A small, strict JSON reader (RFC 8259) for replies from outside: no comments, no trailing commas, no NaN
// literals, bounded depth and size. Errors give the byte offset and say what was expected.
#include <fmt/format.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <memory>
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

namespace detail {

class Reader {
 public:
  Reader(std::string_view text, const Limits& limits) : text_(text), limits_(limits) {}

  result<Value> document() {
    if (text_.size() > limits_.max_bytes)
      return fail(errc::invalid_reply,
                  fmt::format("JSON too large: {} bytes (limit {})", text_.size(), limits_.max_bytes));
    skip_space();
    Value v;
    if (!value(v, 0)) return error_;
    skip_space();
    if (pos_ != text_.size()) return bad("unexpected text after the JSON value");
    return v;
  }

 private:
  unexpected bad(std::string what) {
    error_ = fail(errc::invalid_reply, fmt::format("invalid JSON at byte {}: {}", pos_, what));
    return error_;
  }
  bool at_end() const noexcept { return pos_ >= text_.size(); }
  char peek() const noexcept { return at_end() ? '\0' : text_[pos_]; }
  void skip_space() {
    while (!at_end() && (peek() == ' ' || peek() == '\t' || peek() == '\n' || peek() == '\r')) ++pos_;
  }
  bool literal(std::string_view word) {
    if (text_.substr(pos_, word.size()) != word) return false;
    pos_ += word.size();
    return true;
  }

  bool value(Value& out, int depth) {
    if (depth > limits_.max_depth) return (bad(fmt::format("nesting deeper than {}", limits_.max_depth)), false);
    switch (peek()) {
      case '{':
        return object(out, depth);
      case '[':
        return array(out, depth);
      case '"': {
        std::string s;
        if (!string(s)) return false;
        out.data = std::move(s);
        return true;
      }
      case 't':
        if (literal("true")) return (out.data = true, true);
        break;
      case 'f':
        if (literal("false")) return (out.data = false, true);
        break;
      case 'n':
        if (literal("null")) return (out.data = nullptr, true);
        break;
      default:
        if (peek() == '-' || (peek() >= '0' && peek() <= '9')) return number(out);
    }
    if (at_end()) return (bad("unexpected end of input, expected a value"), false);
    return (bad(fmt::format("unexpected character '{}', expected a value", peek())), false);
  }

  bool number(Value& out) {
    const std::size_t start = pos_;
    if (peek() == '-') ++pos_;
    if (peek() == '0') {
      ++pos_;
    } else if (peek() >= '1' && peek() <= '9') {
      while (peek() >= '0' && peek() <= '9') ++pos_;
    } else {
      return (bad("a number needs digits"), false);
    }
    if (peek() == '.') {
      ++pos_;
      if (!(peek() >= '0' && peek() <= '9')) return (bad("a digit must follow the decimal point"), false);
      while (peek() >= '0' && peek() <= '9') ++pos_;
    }
    if (peek() == 'e' || peek() == 'E') {
      ++pos_;
      if (peek() == '+' || peek() == '-') ++pos_;
      if (!(peek() >= '0' && peek() <= '9')) return (bad("a digit must follow the exponent"), false);
      while (peek() >= '0' && peek() <= '9') ++pos_;
    }
    const std::string token(text_.substr(start, pos_ - start));
    out.data = std::strtod(token.c_str(), nullptr);  // out of range becomes +-inf: validation refuses it
    return true;
  }

  static void append_utf8(std::string& s, std::uint32_t cp) {
    if (cp < 0x80) {
      s.push_back(static_cast<char>(cp));
    } else if (cp < 0x800) {
      s.push_back(static_cast<char>(0xC0 | (cp >> 6)));
      s.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else if (cp < 0x10000) {
      s.push_back(static_cast<char>(0xE0 | (cp >> 12)));
      s.push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
      s.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else {
      s.push_back(static_cast<char>(0xF0 | (cp >> 18)));
      s.push_back(static_cast<char>(0x80 | ((cp >> 12) & 0x3F)));
      s.push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
      s.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    }
  }
  bool hex4(std::uint32_t& cp) {
    cp = 0;
    for (int i = 0; i < 4; ++i) {
      const char c = peek();
      cp <<= 4;
      if (c >= '0' && c <= '9')
        cp |= static_cast<std::uint32_t>(c - '0');
      else if (c >= 'a' && c <= 'f')
        cp |= static_cast<std::uint32_t>(c - 'a' + 10);
      else if (c >= 'A' && c <= 'F')
        cp |= static_cast<std::uint32_t>(c - 'A' + 10);
      else
        return (bad("\\u needs four hex digits"), false);
      ++pos_;
    }
    return true;
  }
  bool string(std::string& out) {
    ++pos_;  // opening quote
    for (;;) {
      if (at_end()) return (bad("unterminated string"), false);
      const char c = text_[pos_];
      if (c == '"') {
        ++pos_;
        return true;
      }
      if (static_cast<unsigned char>(c) < 0x20) return (bad("control character in a string"), false);
      if (c != '\\') {
        out.push_back(c);
        ++pos_;
        continue;
      }
      ++pos_;
      const char e = peek();
      ++pos_;
      switch (e) {
        case '"':
          out.push_back('"');
          break;
        case '\\':
          out.push_back('\\');
          break;
        case '/':
          out.push_back('/');
          break;
        case 'b':
          out.push_back('\b');
          break;
        case 'f':
          out.push_back('\f');
          break;
        case 'n':
          out.push_back('\n');
          break;
        case 'r':
          out.push_back('\r');
          break;
        case 't':
          out.push_back('\t');
          break;
        case 'u': {
          std::uint32_t cp = 0;
          if (!hex4(cp)) return false;
          if (cp >= 0xD800 && cp <= 0xDBFF) {  // a surrogate pair
            std::uint32_t low = 0;
            if (!literal("\\u") || !hex4(low) || low < 0xDC00 || low > 0xDFFF)
              return (bad("unpaired UTF-16 surrogate"), false);
            cp = 0x10000 + ((cp - 0xD800) << 10) + (low - 0xDC00);
          } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
            return (bad("unpaired UTF-16 surrogate"), false);
          }
          append_utf8(out, cp);
          break;
        }
        default:
          --pos_;
          return (bad("invalid escape in a string"), false);
      }
    }
  }
  bool array(Value& out, int depth) {
    ++pos_;
    Array items;
    skip_space();
    if (peek() == ']') {
      ++pos_;
      out.data = std::move(items);
      return true;
    }
    for (;;) {
      skip_space();
      if (peek() == ']') return (bad("trailing comma in an array"), false);
      Value item;
      if (!value(item, depth + 1)) return false;
      items.push_back(std::move(item));
      skip_space();
      if (peek() == ',') {
        ++pos_;
        continue;
      }
      if (peek() == ']') {
        ++pos_;
        out.data = std::move(items);
        return true;
      }
      return (bad("expected ',' or ']' in an array"), false);
    }
  }
  bool object(Value& out, int depth) {
    ++pos_;
    Object members;
    skip_space();
    if (peek() == '}') {
      ++pos_;
      out.data = std::move(members);
      return true;
    }
    for (;;) {
      skip_space();
      if (peek() == '}') return (bad("trailing comma in an object"), false);
      if (peek() != '"') return (bad("expected a quoted member name"), false);
      std::string key;
      if (!string(key)) return false;
      for (const auto& member : members)
        if (member.first == key) return (bad(fmt::format("duplicate member \"{}\"", key)), false);
      skip_space();
      if (peek() != ':') return (bad("expected ':' after a member name"), false);
      ++pos_;
      skip_space();
      Value item;
      if (!value(item, depth + 1)) return false;
      members.emplace_back(std::move(key), std::move(item));
      skip_space();
      if (peek() == ',') {
        ++pos_;
        continue;
      }
      if (peek() == '}') {
        ++pos_;
        out.data = std::move(members);
        return true;
      }
      return (bad("expected ',' or '}' in an object"), false);
    }
  }

  std::string_view text_;
  Limits limits_;
  std::size_t pos_ = 0;
  unexpected error_{};
};

}  // namespace detail

/// Parses one complete JSON document.
inline result<Value> parse(std::string_view text, const Limits& limits = {}) {
  return detail::Reader(text, limits).document();
}

/// Finds the JSON object in a model's reply: the content of the first ```json (or ```) fence if there is one,
/// otherwise the first balanced {...} (braces inside strings ignored). Returns the object's text.
inline result<std::string_view> extract_object(std::string_view reply) {
  std::string_view body = reply;
  if (const auto fence = reply.find("```"); fence != std::string_view::npos) {
    auto start = reply.find('\n', fence);
    const auto close = start == std::string_view::npos ? start : reply.find("```", start);
    if (close == std::string_view::npos) return fail(errc::invalid_reply, "a ``` code fence is never closed");
    body = reply.substr(start + 1, close - start - 1);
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
