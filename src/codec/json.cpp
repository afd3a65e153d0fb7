// json::parse on simdjson. The DOM parser (runtime-dispatched SIMD kernels) reads the document; the tree is
// copied into json::Value with the checks simdjson does not make (duplicate member names, the depth limit).
// When anything is wrong, a second, slow pass with the On-Demand API finds WHERE (a byte offset) so that the
// message can say what was expected there — the judge gets it back verbatim.
#include <simdjson.h>

#include <fmt/format.h>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "spotter/codec/json.hpp"
#include "spotter/codec/utf8.hpp"

namespace spotter::json {
namespace {

namespace dom = simdjson::dom;
namespace od = simdjson::ondemand;

/// One parser and one padded copy of the input per thread: both keep their capacity between calls.
struct ThreadReader {
  dom::parser parser;
  std::vector<char> padded;
};
ThreadReader& thread_reader() {
  thread_local ThreadReader reader;
  return reader;
}

unexpected error_at(std::size_t offset, const std::string& what) {
  return fail(errc::invalid_reply, fmt::format("invalid JSON at byte {}: {}", offset, what));
}

// ---- the slow pass: where is the error? ----------------------------------------------------------------

struct Located {
  std::size_t offset = 0;
  std::string what;
};

class Locator {
 public:
  Locator(std::string_view text, int max_depth) : text_(text), max_depth_(max_depth) {}

  /// The first problem in the text, or nullopt if the On-Demand pass finds none.
  std::optional<Located> find() {
    simdjson::padded_string padded(text_);
    od::parser parser;
    od::document doc;
    if (auto e = parser.iterate(padded).get(doc)) return from_code(e, nullptr);
    base_ = padded.data();
    doc_ = &doc;
    od::json_type type;
    if (auto e = doc.type().get(type)) return from_code(e, location(doc));
    if (type == od::json_type::object || type == od::json_type::array) {
      od::value root;
      if (auto e = doc.get_value().get(root)) return from_code(e, location(doc));
      if (!walk(root, 0)) return found_;
    } else if (!scalar(doc)) {
      return found_;
    }
    const char* rest = nullptr;
    if (!doc.current_location().get(rest)) return Located{offset(rest), "unexpected text after the JSON value"};
    return std::nullopt;
  }

 private:
  static const char* location(od::document& doc) {
    const char* at = nullptr;
    return doc.current_location().get(at) ? nullptr : at;
  }
  std::size_t offset(const char* at) const {
    return at == nullptr || base_ == nullptr ? text_.size() : static_cast<std::size_t>(at - base_);
  }
  char previous_significant(std::size_t at) const {
    while (at > 0) {
      const char c = text_[--at];
      if (c != ' ' && c != '\t' && c != '\n' && c != '\r') return c;
    }
    return '\0';
  }

  /// A message for simdjson's error `code` at `at` (nullptr: the end of the text).
  Located from_code(simdjson::error_code code, const char* at) const {
    const std::size_t where = offset(at);
    switch (code) {
      case simdjson::UTF8_ERROR:
        return {first_invalid_utf8(text_) == std::string_view::npos ? 0 : first_invalid_utf8(text_),
                "the text is not valid UTF-8"};
      case simdjson::UNCLOSED_STRING:
        return {text_.size(), "unterminated string"};
      case simdjson::EMPTY:
        return {text_.size(), "unexpected end of input, expected a value"};
      case simdjson::NUMBER_ERROR:
        return {where, number_problem(where)};
      case simdjson::T_ATOM_ERROR:
      case simdjson::F_ATOM_ERROR:
      case simdjson::N_ATOM_ERROR:
        return {where, "invalid literal (expected true, false or null)"};
      case simdjson::STRING_ERROR:
        return {where, "invalid escape in a string"};
      case simdjson::DEPTH_ERROR:
        return {where, fmt::format("nesting deeper than {}", max_depth_)};
      default:
        break;
    }
    if (where >= text_.size()) return {text_.size(), "unexpected end of input"};
    const char c = text_[where];
    const char before = previous_significant(where);
    if ((c == '}' || c == ']') && before == ',')
      return {where, c == '}' ? "trailing comma in an object" : "trailing comma in an array"};
    if (before == '{' || (before == ',' && c != '"' && inside_object(where)))
      return {where, "expected a quoted member name"};
    if (before == '"' && c != ':' && c != ',' && c != '}' && c != ']')
      return {where, "expected ':' after a member name"};
    if (before == ':' || before == '[' || before == ',')
      return {where, fmt::format("unexpected character '{}', expected a value", printable_excerpt({&c, 1}, 8))};
    return {where, fmt::format("unexpected character '{}'", printable_excerpt({&c, 1}, 8))};
  }

  std::string number_problem(std::size_t at) const {
    std::size_t end = at;
    while (end < text_.size() && std::strchr("+-0123456789.eE", text_[end]) != nullptr && text_[end] != '\0') ++end;
    const std::string token(text_.substr(at, end - at));
    char* stop = nullptr;
    const double value = std::strtod(token.c_str(), &stop);
    if (!token.empty() && stop == token.c_str() + token.size() && std::isinf(value))
      return "number out of range (" + printable_excerpt(token, 24) + ")";
    return "invalid number (" + printable_excerpt(token, 24) + ")";
  }

  // Whether the innermost open container before `at` is an object (a cheap scan, on the error path only).
  bool inside_object(std::size_t at) const {
    std::vector<char> open;
    bool in_string = false;
    for (std::size_t i = 0; i < at; ++i) {
      const char c = text_[i];
      if (in_string) {
        if (c == '\\')
          ++i;
        else if (c == '"')
          in_string = false;
      } else if (c == '"') {
        in_string = true;
      } else if (c == '{' || c == '[') {
        open.push_back(c);
      } else if ((c == '}' || c == ']') && !open.empty()) {
        open.pop_back();
      }
    }
    return !open.empty() && open.back() == '{';
  }

  bool failed(simdjson::error_code code, const char* at) {
    found_ = from_code(code, at);
    return false;
  }
  const char* here(od::value& v) {
    const char* at = nullptr;
    return v.current_location().get(at) ? nullptr : at;
  }

  bool scalar(od::document& doc) {
    od::json_type type;
    if (auto e = doc.type().get(type)) return failed(e, location(doc));
    simdjson::error_code e = simdjson::SUCCESS;
    switch (type) {
      case od::json_type::number: {
        double d;
        e = doc.get_double().get(d);
        break;
      }
      case od::json_type::string: {
        std::string_view s;
        e = doc.get_string().get(s);
        break;
      }
      case od::json_type::boolean: {
        bool b;
        e = doc.get_bool().get(b);
        break;
      }
      default: {
        bool null = false;
        e = doc.is_null().get(null);
        if (!e && !null) e = simdjson::N_ATOM_ERROR;
      }
    }
    return e ? failed(e, location(doc)) : true;
  }

  bool walk(od::value value, int depth) {
    if (depth > max_depth_) return failed(simdjson::DEPTH_ERROR, here(value));
    od::json_type type;
    if (auto e = value.type().get(type)) return failed(e, here(value));
    switch (type) {
      case od::json_type::object: {
        od::object object;
        if (auto e = value.get_object().get(object)) return failed(e, here(value));
        std::vector<std::string> keys;
        for (auto field : object) {
          od::field member;
          if (auto e = std::move(field).get(member)) return failed(e, at_error());
          std::string_view key;
          const char* key_at = member.key().raw() - 1;  // the opening quote
          if (auto e = member.unescaped_key().get(key)) return failed(e, key_at);
          for (const auto& k : keys)
            if (k == key) {
              found_ = Located{offset(key_at), fmt::format("duplicate member \"{}\"", printable_excerpt(key, 40))};
              return false;
            }
          keys.emplace_back(key);
          if (!walk(member.value(), depth + 1)) return false;
        }
        return true;
      }
      case od::json_type::array: {
        od::array array;
        if (auto e = value.get_array().get(array)) return failed(e, here(value));
        for (auto element : array) {
          od::value item;
          if (auto e = std::move(element).get(item)) return failed(e, at_error());
          if (!walk(item, depth + 1)) return false;
        }
        return true;
      }
      case od::json_type::number: {
        const char* at = here(value);
        double d;
        if (auto e = value.get_double().get(d)) return failed(e, at);
        return true;
      }
      case od::json_type::string: {
        const char* at = here(value);
        std::string_view s;
        if (auto e = value.get_string().get(s)) return failed(e, at);
        return true;
      }
      case od::json_type::boolean: {
        const char* at = here(value);
        bool b;
        if (auto e = value.get_bool().get(b)) return failed(e, at);
        return true;
      }
      case od::json_type::null: {
        const char* at = here(value);
        bool null = false;
        if (auto e = value.is_null().get(null)) return failed(e, at);
        if (!null) return failed(simdjson::N_ATOM_ERROR, at);
        return true;
      }
    }
    return true;
  }
  // After an iteration error the document's iterator stands at the offending token.
  const char* at_error() { return location(*doc_); }

  std::string_view text_;
  int max_depth_;
  const char* base_ = nullptr;
  od::document* doc_ = nullptr;
  Located found_;
};

// ---- the fast pass: DOM to Value -----------------------------------------------------------------------

struct Converter {
  int max_depth;
  bool problem = false;  // a duplicate member or too deep: the Locator says where

  Value convert(dom::element element, int depth) {
    Value out;
    if (depth > max_depth) {
      problem = true;
      return out;
    }
    switch (element.type()) {
      case dom::element_type::OBJECT: {
        Object members;
        for (auto [key, value] : dom::object(element)) {
          for (const auto& m : members)
            if (m.first == key) problem = true;
          members.emplace_back(std::string(key), convert(value, depth + 1));
          if (problem) return out;
        }
        out.data = std::move(members);
        break;
      }
      case dom::element_type::ARRAY: {
        Array items;
        for (auto item : dom::array(element)) {
          items.push_back(convert(item, depth + 1));
          if (problem) return out;
        }
        out.data = std::move(items);
        break;
      }
      case dom::element_type::STRING:
        out.data = std::string(std::string_view(element));
        break;
      case dom::element_type::INT64:
        out.exact = std::int64_t(element);
        out.data = static_cast<double>(std::int64_t(element));
        break;
      case dom::element_type::UINT64:
        out.exact = std::uint64_t(element);
        out.data = static_cast<double>(std::uint64_t(element));
        break;
      case dom::element_type::DOUBLE:
        out.data = double(element);
        break;
      case dom::element_type::BOOL:
        out.data = bool(element);
        break;
      case dom::element_type::NULL_VALUE:
        break;
    }
    return out;
  }
};

result<Value> located_error(std::string_view text, const Limits& limits, simdjson::error_code code) {
  if (auto located = Locator(text, limits.max_depth).find()) return error_at(located->offset, located->what);
  // The slow pass saw nothing wrong: report simdjson's own words.
  return fail(errc::invalid_reply, fmt::format("invalid JSON: {}", simdjson::error_message(code)));
}

}  // namespace

result<Value> parse(std::string_view text, const Limits& limits) {
  if (text.size() > limits.max_bytes)
    return fail(errc::invalid_reply, fmt::format("JSON too large: {} bytes (limit {})", text.size(), limits.max_bytes));
  ThreadReader& reader = thread_reader();
  reader.padded.resize(text.size() + simdjson::SIMDJSON_PADDING);
  if (!text.empty()) std::memcpy(reader.padded.data(), text.data(), text.size());
  dom::element root;
  if (auto e = reader.parser.parse(reader.padded.data(), text.size(), false).get(root))
    return located_error(text, limits, e);
  Converter converter{limits.max_depth};
  Value value = converter.convert(root, 0);
  if (converter.problem) return located_error(text, limits, simdjson::TAPE_ERROR);
  return value;
}

}  // namespace spotter::json
