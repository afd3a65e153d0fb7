#pragma once
// One place per name: an enum's names sit beside it, in an `enum_names<E>` specialisation, and every printer,
// parser and serializer goes through to_string() / from_string<E>() below. A static_assert next to each table
// checks that it names every enumerator (the last enumerator + 1 == the number of names).
#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>

namespace spotter {

/// Specialise with `static constexpr std::array<std::string_view, N> names{...}` in enumerator order.
template <class E>
struct enum_names;

template <class E>
concept NamedEnum = std::is_enum_v<E> && requires {
  enum_names<E>::names.size();
};

/// True when the table of E names exactly the enumerators 0..last.
template <NamedEnum E>
constexpr bool names_every_enumerator(E last) noexcept {
  return enum_names<E>::names.size() == static_cast<std::size_t>(last) + 1;
}

template <NamedEnum E>
constexpr std::string_view to_string(E value) noexcept {
  const auto index = static_cast<std::size_t>(value);
  return index < enum_names<E>::names.size() ? enum_names<E>::names[index] : std::string_view("?");
}

template <NamedEnum E>
constexpr std::optional<E> from_string(std::string_view name) noexcept {
  for (std::size_t i = 0; i < enum_names<E>::names.size(); ++i)
    if (enum_names<E>::names[i] == name) return static_cast<E>(i);
  return std::nullopt;
}

/// The names as `"a" | "b" | "c"`, for messages that say what was expected.
template <NamedEnum E>
std::string choices_text() {
  std::string out;
  for (auto name : enum_names<E>::names) {
    out += out.empty() ? "\"" : " | \"";
    out += name;
    out += '"';
  }
  return out;
}

}  // namespace spotter
