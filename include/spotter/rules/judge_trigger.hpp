#pragma once
// When the judge is called (METHOD.md, "Screening and the judge trigger"). Pure function of the check
// history.
#include <array>
#include <span>
#include <string>
#include <string_view>

#include "spotter/core/names.hpp"

namespace spotter::rules {

enum class TriggerMode {
  two_consecutive_flags,  // default: two consecutive flagged checks, or at once on empty-gripper evidence
  one_flag,               // short-context preset: one flagged check suffices
  every_window,           // "no screener" mode: the judge examines every window
};
}  // namespace spotter::rules
namespace spotter {
template <>
struct enum_names<rules::TriggerMode> {
  static constexpr std::array<std::string_view, 3> names{"two_consecutive_flags", "one_flag", "every_window"};
};
static_assert(names_every_enumerator(rules::TriggerMode::every_window));
}  // namespace spotter
namespace spotter::rules {

/// What one completed check recorded.
struct CheckRecord {
  bool flagged = false;
  bool empty_grasp = false;
  bool judge_called = false;  // its flags were consumed by a judge call
  bool intervened = false;    // the judge's verdict led to a repair
};

struct Trigger {
  bool call_judge = false;
  bool verification = false;  // observation-only check of the window after a repair
  std::string_view reason;    // a fixed text
};

/// `previous` are the earlier checks of the episode, oldest first; `current` holds this check's flags.
/// A judge call consumes the flags that led to it, so a streak of flags calls the judge every second check,
/// not every check.
inline Trigger judge_trigger(std::span<const CheckRecord> previous, const CheckRecord& current, TriggerMode mode,
                             bool verification_pending) {
  if (verification_pending) return {true, true, "verification of the previous repair"};
  if (mode == TriggerMode::every_window) return {true, false, "no-screener mode: every window"};
  if (mode == TriggerMode::one_flag) {
    if (current.flagged) return {true, false, "flagged check (one flag suffices)"};
    return {};
  }
  const CheckRecord* last = previous.empty() ? nullptr : &previous[previous.size() - 1];
  const CheckRecord* before_last = previous.size() < 2 ? nullptr : &previous[previous.size() - 2];
  if (current.flagged && last != nullptr && last->flagged && !last->judge_called)
    return {true, false, "two consecutive flagged checks"};
  const bool recently_intervened =
      (last != nullptr && last->intervened) || (before_last != nullptr && before_last->intervened);
  if (current.empty_grasp && !recently_intervened) return {true, false, "new empty-gripper evidence"};
  return {};
}

}  // namespace spotter::rules
