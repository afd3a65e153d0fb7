#pragma once
// How an episode ended, and its figures.
#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/names.hpp"
#include "spotter/core/trace_summary.hpp"

namespace spotter {

enum class EndReason {
  terminated,      // the caller's termination predicate held (e.g. the simulator's success oracle)
  budget_spent,    // the step budget T is used up
  policy_failure,  // the policy failed (or returned an invalid chunk); detail says how
  env_failure,     // the environment failed; detail says how
  invalid_config,  // the episode config was rejected before anything ran
  cancelled,       // the coroutine awaiting run_episode() was cancelled (an e-stop, a watchdog): the robot was told
                   // to hold; detail says which cancellation
};

template <>
struct enum_names<EndReason> {
  static constexpr std::array<std::string_view, 6> names{"terminated",  "budget_spent",   "policy_failure",
                                                         "env_failure", "invalid_config", "cancelled"};
};
static_assert(names_every_enumerator(EndReason::cancelled));

struct EpisodeResult {
  EndReason end_reason = EndReason::budget_spent;
  std::string end_detail;
  std::int64_t steps_used = 0;        // every executed step, repairs included
  int interventions = 0;              // repairs started
  std::vector<int> unchecked_chunks;  // policy chunks never screened (without a screener: never judged), in order:
                                      // the episode ended first
  TraceSummary summary;               // derived from the trace
};

}  // namespace spotter
