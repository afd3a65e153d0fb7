#pragma once
// Budgets of a repair and the verification rule (METHOD.md, "The judge"). Pure functions.
#include <optional>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/plan.hpp"

namespace spotter::rules {

struct RepairBudgets {
  int max_interventions = 8;  // per episode (3 in the short-context preset)
  int max_segments = 3;       // per intervention
  int max_primitives = 8;     // per intervention, over all its segments
};

inline bool may_intervene(int interventions_used, const RepairBudgets& budgets) noexcept {
  return interventions_used < budgets.max_interventions;
}

/// Whether a segment may run, given what this intervention has used so far.
inline result<void> check_segment(const Segment& segment, int segments_used, int primitives_used,
                                  const RepairBudgets& budgets) {
  if (segment.steps.empty()) return fail(errc::invalid_input, "the plan segment has no steps");
  if (segments_used >= budgets.max_segments)
    return fail(errc::budget_exhausted, "segment budget spent: " + std::to_string(segments_used) + " of " +
                                            std::to_string(budgets.max_segments) + " segments used");
  const int left = budgets.max_primitives - primitives_used;
  if (static_cast<int>(segment.steps.size()) > left)
    return fail(errc::budget_exhausted, "the segment has " + std::to_string(segment.steps.size()) +
                                            " primitives but only " + std::to_string(left) + " of " +
                                            std::to_string(budgets.max_primitives) + " are left");
  return ok();
}

/// After a failed expectation the next intervention must try a different KIND of repair, not a new offset
/// (core/plan.hpp defines a kind).
inline result<void> check_repair_kind(const RepairKind& proposed, const RepairKind& failed) {
  if (!failed.empty() && proposed == failed)
    return fail(errc::invalid_input, "the previous repair of this kind (" + proposed.text() +
                                         ") did not meet its expectation; try a different kind of repair, not a "
                                         "new offset");
  return ok();
}

}  // namespace spotter::rules
