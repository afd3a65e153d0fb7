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
  stale_chunks,    // overlapped inference: OverlapOptions::max_discards replies in a row came too late to be used
};

template <>
struct enum_names<EndReason> {
  static constexpr std::array<std::string_view, 7> names{
      "terminated", "budget_spent", "policy_failure", "env_failure", "invalid_config", "cancelled", "stale_chunks"};
};
static_assert(names_every_enumerator(EndReason::stale_chunks));

/// How smooth the policy's motion was where chunks meet (the two figures Soft-RTC reports), over the arms' motion
/// columns of the executed actions (every column but each arm's gripper), against the same figures inside chunks.
struct SeamStats {
  int seams = 0;         // boundaries between consecutive policy chunks (a repair between: none)
  double jump_mean = 0;  // |a_first(new) - a_last(old)| at seams (action units)
  double jump_max = 0;
  double inside_change_median = 0;  // |a_t+1 - a_t| between steps of one chunk
  double jerk_mean = 0;             // |a_t+1 - 2 a_t + a_t-1| with the seam between t-1 and t+1
  double inside_jerk_median = 0;    // the same inside chunks
};

struct EpisodeResult {
  EndReason end_reason = EndReason::budget_spent;
  std::string end_detail;
  std::int64_t steps_used = 0;        // every executed step, repairs included
  int interventions = 0;              // repairs started
  std::vector<int> unchecked_chunks;  // policy chunks never screened (without a screener: never judged), in order:
                                      // the episode ended first
  TraceSummary summary;               // derived from the trace
  SeamStats seams;                    // of the executed policy chunks
};

}  // namespace spotter
