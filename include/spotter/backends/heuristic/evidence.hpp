#pragma once
// What the no-network screener and judge read in recorded chunks, shared by both: each arm's target from its clause
// of the instruction, the wrist camera of an arm, a hand that holds another object, a let-go in the air, a pull
// let go of short, the episode's chunks so far.
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/heuristic/colour_perception.hpp"
#include "spotter/concepts.hpp"
#include "spotter/rules/screening_rules.hpp"

namespace spotter::heuristic {

/// What a repair goes for: the region of the instruction's colour word; a handle is grasped and held, not lifted.
struct RepairTarget {
  ColourWord colour;
  bool handle = false;
};

/// The target of an instruction: its first colour word; a handle when it speaks of a drawer's handle.
inline std::optional<RepairTarget> target_of(std::string_view instruction) {
  const auto colours = colours_in(instruction);
  if (colours.empty()) return std::nullopt;
  return RepairTarget{colours.front(), instruction.find("handle") != std::string_view::npos};
}

/// What each arm goes for. A bimanual instruction gives each arm a clause ("hold the drawer open by its yellow
/// handle with the left arm and put the red cube in it with the right arm"; arm 0 is the left); any other
/// instruction is arm 0's.
inline std::vector<std::optional<RepairTarget>> arm_targets(std::string_view instruction) {
  constexpr std::string_view arm_words[2] = {"left arm", "right arm"};
  if (instruction.find(arm_words[0]) == std::string_view::npos &&
      instruction.find(arm_words[1]) == std::string_view::npos)
    return {target_of(instruction)};
  std::vector<std::optional<RepairTarget>> targets(2);
  for (std::size_t from = 0; from <= instruction.size();) {
    const std::size_t end = std::min(instruction.find(" and ", from), instruction.size());
    const std::string_view clause = instruction.substr(from, end - from);
    for (std::size_t arm = 0; arm < 2; ++arm)
      if (clause.find(arm_words[arm]) != std::string_view::npos) targets[arm] = target_of(clause);
    from = end + 5;
  }
  return targets;
}

/// An arm's wrist camera: "wrist" on arm 0, "wrist1" on arm 1.
inline std::string wrist_camera(int arm) { return arm == 0 ? "wrist" : fmt::format("wrist{}", arm); }

/// The chunk ended with the arm's hand closed on something (between empty and blocked-open) and lifted (above
/// 10 cm: the held object hangs in its wrist camera's view, between the fingers), and that view is dominated by
/// another colour word than the target's: that word.
inline std::optional<std::string> holds_other(const ChunkRecord& chunk, const ColourWord& target, double empty_mm,
                                              double open_mm, int arm_index = 0) {
  const auto a = static_cast<std::size_t>(arm_index);
  if (arm_index < 0 || a >= chunk.arms.size() || chunk.frames.empty()) return std::nullopt;
  const auto& arm = chunk.arms[a];
  if (arm.gripper_command <= 0 || arm.aperture_mm < empty_mm || arm.aperture_mm >= open_mm ||
      arm.ee_pose_end.translation().z() < 0.10)
    return std::nullopt;
  const std::string camera = wrist_camera(arm_index);
  for (const auto& named : chunk.frames.back().images)
    if (named.camera == camera && !named.image.empty()) {
      const HeldLook look = held_look(named.image, target);
      if (look.target_share >= 0.2 || !look.looks || look.looks->word == target.word) return std::nullopt;
      return std::string(look.looks->word);
    }
  return std::nullopt;
}

/// The gripper of the event's arm opened with something in it (between empty and blocked-open when the chunk
/// began) above a height: a drop, not a placement (the table is z = 0).
inline bool let_go_in_air(const ChunkRecord& chunk, const GripperEvent& e, double empty_mm, double open_mm,
                          double height_m) {
  const auto arm = static_cast<std::size_t>(e.arm);
  if (e.kind != GripperEventKind::opened || e.arm < 0 || arm >= chunk.arms.size()) return false;
  const double before = chunk.arms[arm].aperture_start_mm;
  return before >= empty_mm && before < open_mm && e.ee_position_m.z() > height_m;
}

/// A hand that let go of what it held close to where it had closed on it: on a handle, a pull that stopped short.
struct ShortPull {
  int chunk = 0;  // the chunk of the opening
  std::int64_t step = 0;
  int arm = 0;
  double pulled_m = 0.0;  // from where it closed to where it opened, across the table [m]
};

/// Every opening in `chunks` (in order) of a hand that held something (between empty and blocked-open when the
/// chunk began) less than `min_pull_m` from where that hand last closed. A closure by a repair is not in the
/// records: the pull after it is measured from the policy's last closure (so it looks longer, never shorter).
inline std::vector<ShortPull> short_pulls(std::span<const ChunkPtr> chunks, double empty_mm, double open_mm,
                                          double min_pull_m) {
  std::vector<ShortPull> found;
  std::vector<std::optional<Eigen::Vector3d>> closed_at;
  for (const auto& chunk : chunks)
    for (const auto& e : chunk->gripper_events) {
      const auto a = static_cast<std::size_t>(e.arm);
      if (e.arm < 0 || a >= chunk->arms.size()) continue;
      if (closed_at.size() <= a) closed_at.resize(a + 1);
      if (e.kind == GripperEventKind::closed) {
        closed_at[a] = e.ee_position_m;
        continue;
      }
      const double before = chunk->arms[a].aperture_start_mm;
      if (closed_at[a] && before >= empty_mm && before < open_mm) {
        const double pulled = (e.ee_position_m - *closed_at[a]).head<2>().norm();
        if (pulled < min_pull_m) found.push_back(ShortPull{chunk->index, e.step, e.arm, pulled});
      }
      closed_at[a].reset();
    }
  return found;
}

/// The episode's chunks so far: its history, or the window when no history is given (a check on its own).
inline std::span<const ChunkPtr> recorded_chunks(const Window& window, const EpisodeView& episode) {
  return episode.history.empty() ? std::span<const ChunkPtr>(window.chunks) : episode.history;
}

}  // namespace spotter::heuristic
