#pragma once
// The kinds of backend a config chooses from, by the names its TOML uses. Each kind has one factory
// (eval/backends.hpp); adding a backend is one enumerator here and one file (docs/adding-a-backend.md).
#include <array>
#include <string_view>

#include "spotter/core/names.hpp"
#include "spotter/runtime/episode_config.hpp"

namespace spotter::eval {

enum class WorldKind { tabletop, remote };             // the embedded MuJoCo world, or a simulator service
enum class PolicyKind { scripted, http_npz, openpi };  // the stand-in VLA, or a policy server
enum class SupervisorKind { heuristic, vlm };          // no network, or VLM servers
enum class JudgeApi { chat, responses };               // the VLM judge's API (the screener speaks chat)
enum class ChunkingPreset { cosmos, pi05 };            // the embodied model's chunking (episode.policy)
enum class LatencyProfileName { none, paper_qwen };    // service times on the virtual clock

/// The preset a name stands for (runtime/episode_config.hpp).
constexpr PolicyPreset preset_of(ChunkingPreset p) { return p == ChunkingPreset::pi05 ? pi05_policy : cosmos_policy; }

}  // namespace spotter::eval

template <>
struct spotter::enum_names<spotter::eval::WorldKind> {
  static constexpr std::array<std::string_view, 2> names{"tabletop", "remote"};
};
template <>
struct spotter::enum_names<spotter::eval::PolicyKind> {
  static constexpr std::array<std::string_view, 3> names{"scripted", "http-npz", "openpi"};
};
template <>
struct spotter::enum_names<spotter::eval::SupervisorKind> {
  static constexpr std::array<std::string_view, 2> names{"heuristic", "vlm"};
};
template <>
struct spotter::enum_names<spotter::eval::JudgeApi> {
  static constexpr std::array<std::string_view, 2> names{"chat", "responses"};
};
template <>
struct spotter::enum_names<spotter::eval::ChunkingPreset> {
  static constexpr std::array<std::string_view, 2> names{"cosmos", "pi05"};
};
template <>
struct spotter::enum_names<spotter::eval::LatencyProfileName> {
  static constexpr std::array<std::string_view, 2> names{"none", "paper-qwen"};
};
static_assert(spotter::names_every_enumerator(spotter::eval::PolicyKind::openpi) &&
              spotter::names_every_enumerator(spotter::eval::WorldKind::remote) &&
              spotter::names_every_enumerator(spotter::eval::SupervisorKind::vlm) &&
              spotter::names_every_enumerator(spotter::eval::JudgeApi::responses) &&
              spotter::names_every_enumerator(spotter::eval::ChunkingPreset::pi05) &&
              spotter::names_every_enumerator(spotter::eval::LatencyProfileName::paper_qwen));
