#pragma once
// Typed reads of a JSON object's members for spotter's own files (result lines, experiment lines).
#include <fmt/format.h>

#include <cstdint>
#include <string>

#include "spotter/codec/json.hpp"

namespace spotter::eval::detail {

/// The first problem is kept.
struct Fields {
  const json::Value& object;
  std::string problem;

  const json::Value* get(const char* key) {
    const json::Value* v = object.find(key);
    if (v == nullptr && problem.empty()) problem = fmt::format("missing \"{}\"", key);
    return v;
  }
  std::string text(const char* key) {
    const json::Value* v = get(key);
    if (v == nullptr) return {};
    if (!v->is_string()) {
      if (problem.empty()) problem = fmt::format("\"{}\" must be a string", key);
      return {};
    }
    return v->string();
  }
  double number(const char* key) {
    const json::Value* v = get(key);
    if (v == nullptr) return 0;
    if (!v->is_number()) {
      if (problem.empty()) problem = fmt::format("\"{}\" must be a number", key);
      return 0;
    }
    return v->number();
  }
  /// A whole number read exactly (seeds and episode numbers go beyond a double's 2^53).
  std::uint64_t whole(const char* key) {
    const json::Value* v = get(key);
    if (v == nullptr) return 0;
    if (!v->uint64()) {
      if (problem.empty()) problem = fmt::format("\"{}\" must be a whole number written as an integer", key);
      return 0;
    }
    return *v->uint64();
  }
  bool boolean(const char* key) {
    const json::Value* v = get(key);
    if (v == nullptr) return false;
    if (!v->is_bool()) {
      if (problem.empty()) problem = fmt::format("\"{}\" must be true or false", key);
      return false;
    }
    return v->boolean();
  }
};

}  // namespace spotter::eval::detail
