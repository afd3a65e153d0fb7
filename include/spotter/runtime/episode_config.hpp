#pragma once
// Every knob of one supervised episode, with the paper's configurations as presets.
#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <utility>

#include "spotter/core/error.hpp"
#include "spotter/core/names.hpp"
#include "spotter/core/time.hpp"
#include "spotter/rules/judge_trigger.hpp"
#include "spotter/rules/repair_rules.hpp"
#include "spotter/rules/screening_rules.hpp"

namespace spotter {

/// Retries of a failed judge call: min(initial * 2^n, max), then the failure is recorded.
struct RetryPolicy {
  int max_attempts = 3;
  duration initial_backoff = milliseconds(500);
  duration max_backoff = seconds(8);

  duration backoff(int failed_attempts) const noexcept {
    duration d = initial_backoff;
    for (int i = 1; i < failed_attempts && d < max_backoff; ++i) d *= 2;
    return d < max_backoff ? d : max_backoff;
  }
};

/// What a VLM judge keeps in its context (used by the VLM backends; the runtime passes it through).
struct ContextLimits {
  int telemetry_rows = 40;                // recent chunks as rows; older ones summarized
  int judge_turns_kept = 20;              // recent turns kept in full after the briefing
  std::int64_t restart_tokens = 110'000;  // restart with a text recap past this many tokens
  bool one_shot_example = false;          // include one example episode (at most 12 images)
};

/// How a new chunk meets the actions executed while it was inferred, for a policy that does not condition on them.
enum class SeamRule {
  hold,   // the robot stands at the end of the frozen prefix until the reply, then goes on from its row d as it is
  blend,  // the same, and the first blend_steps rows fade linearly from the old chunk's continuation (or its last
          // executed action) into the new; a chunk asked for at a boundary fades in from that action too
};
template <>
struct enum_names<SeamRule> {
  static constexpr std::array<std::string_view, 2> names{"hold", "blend"};
};
static_assert(names_every_enumerator(SeamRule::blend));

/// Inference overlapped with execution (real-time chunking). Off: the paper's observe -> infer -> execute, with the
/// robot standing while the policy thinks. On: the next chunk is asked for while this one executes, from the
/// observation `observe_before_end_steps` before it ends; the actions executed meanwhile are frozen, and the new
/// chunk starts at its row d, d being the number of those actually executed (measured, never estimated).
struct OverlapOptions {
  bool enabled = false;
  int observe_before_end_steps = 0;  // s [control steps]; 0 or more than the chunk: as the chunk starts
  SeamRule seam = SeamRule::blend;
  int blend_steps = 6;     // blend: the window [control steps] (6: the schedule benchmark's seams within 2x)
  int max_wait_steps = 8;  // a reply that keeps the robot standing longer than this after its frozen prefix is
                           // stale: discarded and asked again [control steps, at the prefix's own measured rate]
  int max_discards = 3;    // this many discarded replies in a row end the episode (stale_chunks)
};

/// Faster supervision than the paper's schedule.
struct SupervisionSchedule {
  /// On a first flagged check (two_consecutive_flags), call the judge at once, beside the next screening: if the
  /// next check flags too, its verdict is already on its way; if it clears, the call is cancelled (its cost so far
  /// is counted as speculative in the trace).
  bool speculative_judge = false;
  /// While the judge deliberates, a second screening lane goes on checking new chunks (so the lead gate opens);
  /// their flags go into the judge's next call. The policy runs further before a repair takes over.
  bool screen_while_judging = false;
};

struct EpisodeConfig {
  std::string task_id;
  std::string instruction;
  std::int64_t step_budget = 0;     // T: every executed step counts, repairs included
  int chunk_steps = 16;             // executed steps per policy chunk (for prompts and views)
  int lead_limit_chunks = 4;        // K: chunk i may start only if i - j <= K
  int screening_period_chunks = 2;  // W: a check every W chunks (sooner at the lead limit)
  rules::TriggerMode trigger = rules::TriggerMode::two_consecutive_flags;
  OverlapOptions overlap;        // off by default
  SupervisionSchedule schedule;  // the paper's by default
  rules::ScreeningRules screening;
  rules::RepairBudgets repair;
  RetryPolicy judge_retry;
  ContextLimits context;
};

/// The embodied model's chunking and the schedule the paper uses with it.
struct PolicyPreset {
  int horizon_steps;      // inferred per call
  int chunk_steps;        // executed per call
  int lead_limit_chunks;  // K
  int screening_period;   // W
  int telemetry_rows;     // full-context telemetry rows
};
inline constexpr PolicyPreset cosmos_policy{32, 16, 4, 2, 40};
inline constexpr PolicyPreset pi05_policy{50, 25, 2, 1, 10};

/// The judge's context configurations of the paper.
enum class ContextPreset { short_context, full_context, one_shot };
template <>
struct enum_names<ContextPreset> {
  static constexpr std::array<std::string_view, 3> names{"short", "full", "1-shot"};
};
static_assert(names_every_enumerator(ContextPreset::one_shot));

/// What make_config() needs, by name: `make_config({.task_id = "PickLime", .instruction = "pick the lime",
/// .step_budget = 540})` is Cosmos Policy with the full context.
struct EpisodeSpec {
  std::string task_id;
  std::string instruction;
  std::int64_t step_budget = 0;  // T
  PolicyPreset policy = cosmos_policy;
  ContextPreset context = ContextPreset::full_context;
  OverlapOptions overlap{};  // inference overlapped with execution (off: the paper's schedule)
  SupervisionSchedule schedule{};
};

/// The paper's configuration of one episode.
inline EpisodeConfig make_config(EpisodeSpec spec) {
  EpisodeConfig config;
  config.task_id = std::move(spec.task_id);
  config.instruction = std::move(spec.instruction);
  config.step_budget = spec.step_budget;
  config.chunk_steps = spec.policy.chunk_steps;
  config.lead_limit_chunks = spec.policy.lead_limit_chunks;
  config.screening_period_chunks = spec.policy.screening_period;
  config.overlap = spec.overlap;
  config.schedule = spec.schedule;
  if (spec.context == ContextPreset::short_context) {
    config.trigger = rules::TriggerMode::one_flag;
    config.repair.max_interventions = 3;
    config.context = {3, 3, 22'000, false};
  } else {
    config.trigger = rules::TriggerMode::two_consecutive_flags;
    config.repair.max_interventions = 8;
    config.context = {spec.policy.telemetry_rows, 20, 110'000, spec.context == ContextPreset::one_shot};
  }
  return config;
}

/// Checks a configuration before an episode runs; the message names the field (src/runtime/episode_config.cpp).
result<void> validate(const EpisodeConfig& config);

}  // namespace spotter
