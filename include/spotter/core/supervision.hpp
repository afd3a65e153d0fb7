#pragma once
// What flows between the runtime and the supervisor's adapters (screener, judge). Only sensor data:
// no simulator state and no success signal can be expressed here.
#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/chunk_record.hpp"
#include "spotter/core/names.hpp"
#include "spotter/core/observation.hpp"
#include "spotter/core/plan.hpp"
#include "spotter/core/usage.hpp"

namespace spotter {

/// Completed chunks z_{j+1..i} taken in by one check, in time order.
struct Window {
  std::vector<ChunkPtr> chunks;

  bool empty() const noexcept { return chunks.empty(); }
  int first_index() const noexcept { return chunks.empty() ? 0 : chunks.front()->index; }
  int last_index() const noexcept { return chunks.empty() ? 0 : chunks.back()->index; }
  std::int64_t first_step() const noexcept { return chunks.empty() ? 0 : chunks.front()->first_step; }
  std::int64_t end_step() const noexcept { return chunks.empty() ? 0 : chunks.back()->end_step; }
};

/// The episode as the supervisor knows it. Views stay valid until the call they were passed to completes.
struct EpisodeView {
  std::string_view task_id;
  std::string_view instruction;
  int chunk_steps = 0;           // executed steps per policy chunk actually in use
  std::int64_t steps_used = 0;   // every executed step so far, repairs included
  std::int64_t step_budget = 0;  // T
  int interventions_used = 0;
  int interventions_budget = 0;
  std::span<const ChunkPtr> history;  // every chunk record so far, in order
};

struct Screening {
  int risk = 0;        // 0..10; anything else is an invalid score and fails closed
  std::string reason;  // one sentence
  Usage usage;
};

enum class Verdict { ok, intervene, giveup };
template <>
struct enum_names<Verdict> {
  static constexpr std::array<std::string_view, 3> names{"ok", "intervene", "giveup"};
};
static_assert(names_every_enumerator(Verdict::giveup));

enum class ExpectationOutcome { held, failed, cannot_tell };
template <>
struct enum_names<ExpectationOutcome> {
  static constexpr std::array<std::string_view, 3> names{"held", "failed", "cannot_tell"};
};
static_assert(names_every_enumerator(ExpectationOutcome::cannot_tell));

enum class JudgeMode {
  decision,      // may intervene
  verification,  // the forced check of the window after a repair: observe only
};
template <>
struct enum_names<JudgeMode> {
  static constexpr std::array<std::string_view, 2> names{"decision", "verification"};
};
static_assert(names_every_enumerator(JudgeMode::verification));

struct JudgeInput {
  JudgeMode mode = JudgeMode::decision;
  Window window;                      // the flagged windows combined, or the verification window
  std::vector<Screening> screenings;  // of the checks that led to this call (may be empty)
  std::string_view trigger;           // why the judge is called (a fixed text)
  EpisodeView episode;
  std::optional<std::string> expectation;  // verification: the previous repair's expectation
  Window before_repair;  // verification: chunks that ran between the verdict and the takeover (stale, pre-repair)
  std::optional<ExpectationOutcome> previous_outcome;  // the last verification's answer
  RepairKind failed_repair_kind;                       // a repair of this kind failed: try another
};

struct Decision {
  Verdict verdict = Verdict::ok;
  std::string diagnosis;                                // δ, short free text
  std::string expectation;                              // e, required with intervene
  Segment plan;                                         // p, the first segment, required with intervene
  std::optional<ExpectationOutcome> expectation_check;  // required in verification mode
  Usage usage;
};

enum class StopReason {
  plan_complete,
  closed_on_nothing,
  overshoot,
  target_clipped,
  servo_missed,
  contact_force,
  budget,
  checkpoint,
  episode_done,
  hand_back,
  refused,  // the segment was refused before any motion (invalid, unsafe or over budget)
};

template <>
struct enum_names<StopReason> {
  static constexpr std::array<std::string_view, 11> names{
      "plan_complete", "closed_on_nothing", "overshoot",    "target_clipped", "servo_missed", "contact_force",
      "budget",        "checkpoint",        "episode_done", "hand_back",      "refused"};
};
static_assert(names_every_enumerator(StopReason::refused));

/// The execution log of one primitive, for the judge.
struct ExecutedStep {
  int step = 0;  // 1-based within the segment
  std::string op;
  int arm = 0;
  Eigen::Vector3d requested_m = Eigen::Vector3d::Zero();  // the target asked for (pixels lifted to 3-D) [m]
  Eigen::Vector3d target_m = Eigen::Vector3d::Zero();     // the target actually servoed to (after caps) [m]
  Eigen::Vector3d before_m = Eigen::Vector3d::Zero();     // end effector before [m]
  Eigen::Vector3d after_m = Eigen::Vector3d::Zero();      // end effector after [m]
  double moved_m = 0.0;                                   // path length [m]
  double aperture_mm = 0.0;                               // after the step [mm]
  double max_force_n = 0.0;                               // during the step [N]
  std::int64_t control_steps = 0;
  std::vector<std::string> flags;  // "clipped", "servo_missed", "overshoot", ...
  std::string note;                // e.g. how a pixel was lifted to 3-D
};

/// What one executed plan segment did, for the judge's review.
struct SegmentReport {
  int primitives_executed = 0;
  std::int64_t control_steps = 0;  // counted against the episode budget
  StopReason stop = StopReason::plan_complete;
  std::string stop_detail;           // why, in words
  std::vector<ExecutedStep> steps;   // structured log
  std::vector<std::string> log;      // one compact line per executed step
  std::vector<ChunkPtr> act_chunks;  // policy chunks run by act steps, screened before the review
};

enum class ReviewVerdict { continue_repair, fixed, giveup };
template <>
struct enum_names<ReviewVerdict> {  // as the judge writes them in its "decision" member
  static constexpr std::array<std::string_view, 3> names{"continue", "fixed", "giveup"};
};
static_assert(names_every_enumerator(ReviewVerdict::giveup));

struct ReviewInput {
  int segment_index = 0;                  // 0-based
  const SegmentReport* report = nullptr;  // the segment just executed
  Observation checkpoint;                 // a fresh observation after the segment
  std::optional<Screening> act_screening;
  std::string_view diagnosis;
  int segments_left = 0;
  int primitives_left = 0;
  EpisodeView episode;
};

struct Review {
  ReviewVerdict verdict = ReviewVerdict::fixed;
  Segment next;  // with continue_repair
  std::string note;
  Usage usage;
};

}  // namespace spotter
