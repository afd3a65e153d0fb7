#pragma once
// Errors as values: adapters and the network report failures through result<T>, never by throwing
// through the scheduler.
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <variant>

#include "spotter/core/names.hpp"

namespace spotter {

enum class errc {
  invalid_input,     // a value from outside (reply, file, config) failed validation
  invalid_reply,     // a model's reply could not be parsed into what was asked
  unavailable,       // a service could not be reached or answered with a server error
  timeout,           // a deadline passed
  cancelled,         // the operation was cancelled
  adapter_failure,   // an adapter reported a failure of its own
  adapter_threw,     // an adapter threw; the runtime caught it at the boundary
  budget_exhausted,  // a step, segment, primitive or intervention budget is spent
  unsafe_motion,     // a motion was refused because it would leave the safe envelope
  deadlock,          // the virtual clock found nothing runnable and nothing to wait for
};

template <>
struct enum_names<errc> {
  static constexpr std::array<std::string_view, 10> names{
      "invalid_input",   "invalid_reply", "unavailable",      "timeout",       "cancelled",
      "adapter_failure", "adapter_threw", "budget_exhausted", "unsafe_motion", "deadlock"};
};
static_assert(names_every_enumerator(errc::deadlock));

struct error {
  errc code = errc::adapter_failure;
  std::string message;  // says what is wrong, naming the field or service

  std::string describe() const { return std::string(to_string(code)) + ": " + message; }
  friend bool operator==(const error&, const error&) = default;
};

/// An error on its way into a result, as std::unexpected: `result<T> r = fail(...)` or `unexpected{r.error()}`.
class unexpected {
 public:
  explicit unexpected(spotter::error e) : error_(std::move(e)) {}
  const spotter::error& error() const& noexcept { return error_; }
  spotter::error&& error() && noexcept { return std::move(error_); }

 private:
  spotter::error error_;
};
inline unexpected fail(errc code, std::string message) { return unexpected{error{code, std::move(message)}}; }

/// A value or an error, with std::expected<T, spotter::error>'s names (has_value, value, error, unexpected,
/// in_place) so a C++23 stack can switch. Unlike std::expected there is no default constructor: a success is
/// always written (`result<void>` as `ok()`), so a result nobody set is a compile error, not a silent success.
template <class T = void>
class [[nodiscard]] result {
 public:
  template <class U = T>
  requires std::is_constructible_v<T, U&&> &&
      (!std::is_same_v<std::remove_cvref_t<U>, result>)&&(!std::is_same_v<std::remove_cvref_t<U>, unexpected>)
          result(U&& value)
      : storage_(std::in_place_index<0>, std::forward<U>(value)) {}  // NOLINT(google-explicit-constructor)
  result(unexpected e)
      : storage_(std::in_place_index<1>, std::move(e).error()) {}  // NOLINT(google-explicit-constructor)

  bool has_value() const noexcept { return storage_.index() == 0; }
  explicit operator bool() const noexcept { return has_value(); }

  T& value() & { return std::get<0>(storage_); }
  const T& value() const& { return std::get<0>(storage_); }
  T&& value() && { return std::get<0>(std::move(storage_)); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }

  const spotter::error& error() const& { return std::get<1>(storage_); }

 private:
  std::variant<T, spotter::error> storage_;
};

template <>
class [[nodiscard]] result<void> {
 public:
  explicit result(std::in_place_t) noexcept {}
  result(unexpected e) : error_(std::move(e).error()), ok_(false) {}  // NOLINT(google-explicit-constructor)
  bool has_value() const noexcept { return ok_; }
  explicit operator bool() const noexcept { return ok_; }
  const spotter::error& error() const& { return error_; }

 private:
  spotter::error error_{};
  bool ok_ = true;
};

/// The success of a result<void>: `co_return ok();`.
inline result<void> ok() noexcept { return result<void>{std::in_place}; }

}  // namespace spotter
