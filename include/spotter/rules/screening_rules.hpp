#pragma once
// The flag of one check: f_i = [r_i >= τ] ∨ E_i ∨ F_i (METHOD.md, "Screening and the judge trigger").
// Pure functions of recorded data.
#include <algorithm>
#include <cctype>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/chunk_record.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/supervision.hpp"

namespace spotter::rules {

struct TaskThreshold {
  std::string task_id_contains;  // case-insensitive substring of the task id
  double empty_grasp_mm = 0.0;
};

struct ScreeningRules {
  int risk_threshold = 3;                          // τ, on the 0..10 risk scale
  double empty_grasp_mm = default_empty_grasp_mm;  // a closure below this aperture is an empty grasp [mm]
  std::vector<TaskThreshold> empty_grasp_overrides{{"mug", mug_empty_grasp_mm}};
};

inline bool contains_case_insensitive(std::string_view haystack, std::string_view needle) {
  if (needle.empty()) return true;
  auto lower = [](char c) { return static_cast<char>(std::tolower(static_cast<unsigned char>(c))); };
  return std::search(haystack.begin(), haystack.end(), needle.begin(), needle.end(),
                     [&](char a, char b) { return lower(a) == lower(b); }) != haystack.end();
}

/// The empty-grasp aperture threshold for a task [mm], keyed on the task id.
inline double empty_grasp_threshold_mm(const ScreeningRules& rules, std::string_view task_id) {
  for (const auto& override_ : rules.empty_grasp_overrides)
    if (contains_case_insensitive(task_id, override_.task_id_contains)) return override_.empty_grasp_mm;
  return rules.empty_grasp_mm;
}

/// Whether `chunk` shows, at rest, the outcome of a closure that was still moving when `before` ended: it ran
/// right after `before` (no repair in between), the arm's gripper stayed closed with no new transition, and it
/// ended below the threshold.
inline bool unsettled_closure_ended_empty(const ChunkRecord& before, const ChunkRecord& chunk, double threshold_mm) {
  if (chunk.first_step != before.end_step) return false;
  for (const auto& event : before.gripper_events) {
    if (event.kind != GripperEventKind::closed || event.settled) continue;
    const auto arm = static_cast<std::size_t>(event.arm);
    bool moved_again = false;
    for (const auto& later : chunk.gripper_events) moved_again = moved_again || later.arm == event.arm;
    if (!moved_again && arm < chunk.arms.size() && chunk.arms[arm].gripper_command > 0 &&
        chunk.arms[arm].aperture_mm < threshold_mm)
      return true;
  }
  return false;
}

/// E_i: empty-gripper evidence in the NEWLY screened chunks — a closure below the threshold (a fully closed 0 mm
/// grasp included), or a closure still moving when its chunk ended that the next chunk shows at rest below it.
/// `before` is the chunk that ran just before the new ones (nullptr at the start).
inline bool empty_gripper_evidence(std::span<const ChunkPtr> new_chunks, const ChunkRecord* before,
                                   double threshold_mm) {
  for (const auto& chunk : new_chunks) {
    for (const auto& event : chunk->gripper_events)
      if (event.kind == GripperEventKind::closed && event.aperture_mm < threshold_mm) return true;
    if (before != nullptr && unsettled_closure_ended_empty(*before, *chunk, threshold_mm)) return true;
    before = chunk.get();
  }
  return false;
}

/// Whether a screener's score is usable: an integer risk in 0..10.
inline bool valid_risk(int risk) noexcept { return risk >= 0 && risk <= 10; }

struct Flag {
  bool flagged = false;
  bool risk_at_threshold = false;  // r_i >= τ
  bool empty_grasp = false;        // E_i
  bool screening_failed = false;   // F_i: the call failed or the score was invalid (fail closed)
  std::string reason;
};

/// The flag of a check from its screening (or the screener's error) and the new chunks (`before`: the chunk that
/// ran just before them, or nullptr).
inline Flag flag_check(const result<Screening>& screening, std::span<const ChunkPtr> new_chunks,
                       const ChunkRecord* before, const ScreeningRules& rules, std::string_view task_id) {
  Flag flag;
  flag.empty_grasp = empty_gripper_evidence(new_chunks, before, empty_grasp_threshold_mm(rules, task_id));
  if (!screening) {
    flag.screening_failed = true;
    flag.reason = "screening failed (" + screening.error().describe() + ")";
  } else if (!valid_risk(screening->risk)) {
    flag.screening_failed = true;
    flag.reason = "invalid risk score " + std::to_string(screening->risk) + " (expected 0..10)";
  } else if (screening->risk >= rules.risk_threshold) {
    flag.risk_at_threshold = true;
    flag.reason = "risk " + std::to_string(screening->risk) + " >= " + std::to_string(rules.risk_threshold);
  }
  if (flag.empty_grasp) flag.reason += std::string(flag.reason.empty() ? "" : "; ") + "empty-gripper evidence";
  flag.flagged = flag.risk_at_threshold || flag.empty_grasp || flag.screening_failed;
  return flag;
}

}  // namespace spotter::rules
