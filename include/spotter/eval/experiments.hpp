#pragma once
// The paper's Section 3.1 on the embedded world: stopped at a failed grasp and asked again with fresh seeds, does the
// policy repair its own error (correction by resampling)? The harness drives the scripted stand-in and the MuJoCo
// world in turn, synchronously (no supervisor, no clock, no cameras), saving the world and the policy at every chunk
// boundary; the grasp-failure oracle is the paper's (its appendix, "Failure detection"), privileged, the harness's
// only. Compiled in spotter::eval.
#include <cstdint>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/stats.hpp"

namespace spotter::eval {

/// What the oracle saw of the carrying arm and the task's object over one executed chunk.
struct ChunkGrasp {
  double closest_m = 1e9;         // the fingertips' point to the object, at its closest [m]
  double aperture_change_mm = 0;  // the largest minus the smallest opening of the gripper over the chunk [mm]
  bool held_at_end = false;
  bool task_done = false;  // the task's success predicate at the chunk's end (a release on the goal is no drop)
};

/// A grasp was attempted: the fingers came within `near_m` of the object (the paper's 5 cm) and the gripper's
/// opening changed by 8 mm or more within the chunk.
bool grasp_attempted(const ChunkGrasp& g, double near_m = 0.05);
/// An attempted grasp failed: the object is not held at the chunk's end (the paper's "not held at the end, or held
/// at the middle and dropped by the end"), unless the task is done (the paper's rule would count a placement as a
/// drop).
bool grasp_failed(const ChunkGrasp& g, double near_m = 0.05);

struct CorrectionAttempt {
  std::uint64_t seed = 0;  // the policy's new seed
  bool lifted = false;     // s_k: the object held and 5 cm above where it rested at a step after the failed
                           // chunk's end (a drop leaves it up when the chunk begins), or the task done
  bool succeeded = false;  // the task done by the end of the rollout
  std::int64_t steps = 0;  // steps of the episode when the rollout ended (the original budget caps it)
};

/// One oracle-detected failure and its resampled attempts: a line of `correction.jsonl`.
struct CorrectionLine {
  EpisodeId id;
  int failed_chunk = 0;             // 1-based: the chunk in which the oracle saw the failed grasp
  std::int64_t failed_at_step = 0;  // steps run when that chunk began (where every attempt restarts)
  std::int64_t budget_steps = 0;    // the episode's step budget (T), which every attempt keeps
  std::string failure;              // what the stand-in had drawn for that grasp ("missed_grasp", ...)
  std::vector<CorrectionAttempt> attempts;
  bool corrected() const noexcept;  // max_k s_k
};

struct CorrectionOptions {
  int attempts = 3;      // seeds per failure, every one executed
  double near_m = 0.05;  // how close the fingers must come for a grasp to count as attempted (the paper's 5 cm)
  std::string out;       // the directory for correction.jsonl (empty: the config's run.out)
};

struct CorrectionRun {
  std::vector<CorrectionLine> lines;  // one per failure, in the set's order
  int episodes = 0;                   // episodes run (tasks with an object to grasp)
  int skipped_tasks = 0;              // episodes of the drawer tasks, which have no object to grasp
  std::string path;                   // correction.jsonl
};

/// Runs every episode of the set with the policy alone (the config's stand-in, its seed and rates, the config's
/// budget) until the oracle's first failed grasp; restores the world and the policy as they were when that chunk
/// began, reseeds the policy and runs to the end of the budget, `attempts` times. Only the scripted policy on the
/// embedded world: anything else is refused, saying so.
result<CorrectionRun> run_correction(const EvalConfig& config, const std::vector<EpisodeId>& episodes,
                                     const CorrectionOptions& options = {});

/// CR = (1/|F|) sum over failures of max_k s_k, with the bootstrap interval over failures (1,000 resamples).
Bootstrap correction_rate(const std::vector<CorrectionLine>& lines, std::uint64_t seed = 12345);

/// A line as JSON, and back (a malformed line is an error naming what is wrong).
std::string to_json(const CorrectionLine& line);
result<CorrectionLine> parse_correction_line(std::string_view text);

/// Every line of a correction.jsonl; "FILE:LINE: what" for the first malformed one.
result<std::vector<CorrectionLine>> read_correction(const std::string& path);

/// The figure as text: failures, CR with its interval, per task, and the seeds' own rates.
std::string render_correction(const std::vector<CorrectionLine>& lines);

}  // namespace spotter::eval
