#pragma once
// How a chat-completions backend is told not to think, with the words a config and an example use for it.
#include <array>
#include <string_view>

#include "spotter/core/names.hpp"

namespace spotter::vlm {

/// How a backend is told not to think (Qwen3 and other reasoning models).
enum class ThinkingOff {
  chat_template_kwargs,   // vLLM, llama.cpp: "chat_template_kwargs": {"enable_thinking": false}
  reasoning_effort_none,  // Ollama: "reasoning_effort": "none"
  not_sent,               // a model without a thinking mode
};
}  // namespace spotter::vlm
template <>
struct spotter::enum_names<spotter::vlm::ThinkingOff> {  // as a config names them
  static constexpr std::array<std::string_view, 3> names{"chat_template_kwargs", "reasoning_effort_none", "none"};
};
static_assert(spotter::names_every_enumerator(spotter::vlm::ThinkingOff::not_sent));
