#pragma once
// The arms of an evaluation: every one runs on the same scenes (TASK:SEED:EPISODE) and, but for the policy alone at
// 1.0x, the same step budget (the config's factor of the task's limit, 1.8x by default).
#include <array>
#include <string_view>

#include "spotter/core/names.hpp"

namespace spotter::eval {

enum class Arm {
  alone_1x,            // the policy alone at 1.0x the step limit
  alone,               // the policy alone at the config's budget factor
  spotter,             // Spotter with the config's preset
  spotter_short,       // ... with the short context (3 telemetry rows, 3 turns, one flag suffices, 3 interventions)
  spotter_full,        // ... with the full context
  spotter_one_shot,    // ... with the full context and one example episode
  no_screener,         // Spotter without the screener: the judge examines every window
  sync,                // Spotter with K = W: every check blocks the policy (a measured run, not an estimate)
  screener_retry,      // the screener's flag triggers a fixed retry (retreat to the pre-grasp pose, open, hand back)
  oracle_retry,        // PRIVILEGED: the simulator's state detects the failure; the same fixed retry
  vlm_led,             // in the manner of Harness VLA: the judge plans every round and execution blocks on it
  spotter_no_lessons,  // Spotter with the config's preset, its judge without the lessons library
};

}  // namespace spotter::eval

template <>
struct spotter::enum_names<spotter::eval::Arm> {
  static constexpr std::array<std::string_view, 12> names{
      "alone-1.0x",  "alone", "spotter",        "spotter-short", "spotter-full", "spotter-1shot",
      "no-screener", "sync",  "screener-retry", "oracle-retry",  "vlm-led",      "spotter-no-lessons"};
};
static_assert(spotter::names_every_enumerator(spotter::eval::Arm::spotter_no_lessons));

namespace spotter::eval {

using spotter::from_string;  // found by argument-dependent lookup on an Arm
using spotter::to_string;

/// One line per arm, for the README and `spotter run --help`.
constexpr std::string_view describe(Arm arm) noexcept {
  constexpr std::array<std::string_view, 12> lines{
      "the policy alone, at 1.0x the task's step limit",
      "the policy alone, at the config's budget factor (1.8x)",
      "Spotter: the policy leads, the screener and judge supervise it with the config's preset",
      "Spotter with the short context (3 rows, 3 turns, 22k tokens; one flag calls the judge; 3 interventions)",
      "Spotter with the full context (40 / 10 rows, 20 turns, 110k tokens; two flags; 8 interventions)",
      "Spotter with the full context and one example episode",
      "Spotter without the screener: the judge examines every window",
      "Spotter with K = W: every check blocks the policy (the measured synchronous schedule)",
      "no judge: a screener flag triggers a fixed retry (retreat to the pre-grasp pose, open, hand back)",
      "PRIVILEGED: the simulator's state detects the failure, then the same fixed retry",
      "VLM-led (Harness VLA style): the judge is consulted on every window and execution blocks on it",
      "Spotter with the config's preset, its judge without the lessons library (supervisor.lessons)",
  };
  return lines[static_cast<std::size_t>(arm)];
}

constexpr bool supervised(Arm arm) noexcept { return arm != Arm::alone_1x && arm != Arm::alone; }
constexpr bool privileged(Arm arm) noexcept { return arm == Arm::oracle_retry; }

}  // namespace spotter::eval
