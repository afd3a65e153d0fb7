#pragma once
// The paper's Section 3.1. Stopped at a failed grasp and asked again with fresh seeds (or told what went wrong), does
// the policy repair its own error (correction by resampling, by language feedback)? Can a scorer tell which of its
// candidates will grasp, at normal states and right after a failure (pairwise ranking)? The harness drives the
// policy (the scripted stand-in, or a policy server's client) and the world (the embedded MuJoCo world, or
// `spotter serve-world`) in turn, synchronously (no supervisor), saving the world, and a copy of the stand-in, at
// chunk boundaries; a server is stateless, its seeds the harness's. The grasp-failure oracle is the paper's (its
// appendix, "Failure detection"): privileged, read by the harness only. Compiled in spotter::eval.
#include <array>
#include <concepts>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "spotter/core/action_chunk.hpp"
#include "spotter/core/arm_state.hpp"
#include "spotter/core/camera.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"
#include "spotter/core/names.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/stats.hpp"

namespace spotter::eval {

/// What the oracle saw of the carrying arm and the task's object over one executed chunk.
struct ChunkGrasp {
  double closest_m = 1e9;         // the fingertips' point to the object, at its closest [m]
  double aperture_change_mm = 0;  // the largest minus the smallest opening of the gripper over the chunk [mm]
  bool held_at_end = false;
  bool held_any = false;        // the object held at some step of the chunk
  bool task_done = false;       // the task's success predicate at the chunk's end (a release on the goal is no drop)
  bool fingers_moving = false;  // still closing: the opening shrank by more than 0.5 mm over the chunk's last step
};

/// A grasp was attempted: the fingers came within `near_m` of the object (the paper's 5 cm) and the gripper's
/// opening changed by 8 mm or more within the chunk.
bool grasp_attempted(const ChunkGrasp& g, double near_m = 0.05);
/// An attempted grasp failed: the object is not held at the chunk's end (the paper's "not held at the end, or held
/// at the middle and dropped by the end"), unless the task is done (the paper's rule would count a placement as a
/// drop).
bool grasp_failed(const ChunkGrasp& g, double near_m = 0.05);

/// The oracle over an episode's chunks: a grasp attempted while the fingers are still closing at a chunk's end is
/// decided at the next chunk's end (the hand may take hold across the boundary, which the paper's rule would call a
/// failure).
struct GraspOracle {
  double near_m = 0.05;
  bool pending = false;  // an attempt is waiting for the next chunk
  /// After each chunk: whether a failed grasp ends with it.
  bool failed_after(const ChunkGrasp& g);
};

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
  std::string failure;              // what the stand-in had drawn for that grasp ("missed_grasp", ...); empty for
                                    // a server
  std::string seen;                 // what the oracle saw: "missed" (never held) or "dropped" (held, then not)
  std::string feedback;             // language feedback: the words every attempt's instruction was extended by
                                    // (empty: resampling alone)
  std::vector<CorrectionAttempt> attempts;
  bool corrected() const noexcept;  // max_k s_k
};

struct CorrectionOptions {
  int attempts = 3;      // seeds per failure, every one executed
  double near_m = 0.05;  // how close the fingers must come for a grasp to count as attempted (the paper's 5 cm)
  bool language_feedback = false;  // each attempt's instruction extended by the oracle's failure in words (a policy
                                   // server: the stand-in reads no instruction)
  std::string out;                 // the directory for correction.jsonl (empty: the config's run.out)
};

struct CorrectionRun {
  std::vector<CorrectionLine> lines;  // one per failure, in the set's order
  int episodes = 0;                   // episodes run (tasks with an object to grasp)
  int skipped_tasks = 0;              // episodes of the drawer tasks, which have no object to grasp
  int skipped_two_arm = 0;            // on a simulator service: episodes of a two-arm task (it drives one arm)
  std::string path;                   // correction.jsonl
};

/// Runs every episode of the set with the policy alone (the config's policy and budget: the stand-in with its seed
/// and rates, or a policy server with the evaluation's seeds) until the oracle's first failed grasp; restores the
/// world and the policy as they were when that chunk began, reseeds the policy (and, with language feedback,
/// extends its instruction) and runs to the end of the budget, `attempts` times. On the embedded world or on
/// `spotter serve-world` (world.kind = "remote": each control step a request, the oracle port for the state;
/// one-arm tasks).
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

// ---- judging a correction: can a scorer tell which candidate will grasp? -----------------------------------

/// normal: the start of the first chunk of an episode in which the object becomes grasped (at most once per
/// episode); post_failure: the instant the oracle sees a failed grasp.
enum class Regime { normal, post_failure };
}  // namespace spotter::eval
template <>
struct spotter::enum_names<spotter::eval::Regime> {
  static constexpr std::array<std::string_view, 2> names{"normal", "post_failure"};
};
static_assert(spotter::names_every_enumerator(spotter::eval::Regime::post_failure));
namespace spotter::eval {

/// What a scorer is given at a saved state: what a deployment has (the instruction, the arms' telemetry, the left
/// camera's image, depth and model) and every candidate's actions, before any is executed.
struct StateView {
  std::uint64_t key = 0;  // names the state (its task, episode, regime and step), the same on every run
  std::string instruction;
  std::vector<ArmState> arms;
  std::vector<double> gripper_commands;  // per arm, -1 open ... +1 closed
  Image left;                            // the left camera, row 0 at the top (empty when no scorer asks for it)
  DepthImage left_depth;
  CameraModel left_camera;
  std::vector<Image> before;            // the left camera at the start of the chunk before the state, then at the
                                        // state (one image at an episode's start; empty unless a scorer needs it)
  int carrier = 0;                      // the arm the task's object is for
  double translation_scale_m = 0.05;    // per unit action per step
  std::vector<ActionChunk> candidates;  // the policy's chunks, one per seed
  // What a policy server returns beside its candidates, when it does (Cosmos Policy: `values`, and `future_*`
  // images with return_future_images): one value, and the imagined frames, per candidate. Empty: none.
  std::vector<double> values;
  std::vector<std::vector<Image>> futures;
};

/// A scorer ranks a state's candidates: one finite number each (higher: more likely to grasp), or an error saying
/// why it cannot (a server that failed). Users plug in theirs; a scorer may be move-only and keep state.
template <class S>
concept CandidateScorer = requires(S& s, const StateView& v) {
  { s.name() } -> std::convertible_to<std::string>;
  { s.needs_images() } -> std::convertible_to<bool>;
  { s.score(v) } -> std::convertible_to<result<std::vector<double>>>;
};

struct AnyCandidateScorer {
  std::string name;
  bool needs_images = false;
  bool needs_before = false;   // StateView::before (a scorer's optional needs_before(): the camera before the state)
  bool needs_futures = false;  // StateView::futures (optional needs_futures(): the server is asked to imagine them)
  std::function<result<std::vector<double>>(const StateView&)> score;
};
/// The scorer, held once (copies of the result share it).
template <CandidateScorer S>
AnyCandidateScorer any_scorer(S scorer) {
  AnyCandidateScorer any;
  any.name = scorer.name();
  any.needs_images = scorer.needs_images();
  if constexpr (requires { scorer.needs_before(); }) any.needs_before = scorer.needs_before();
  if constexpr (requires { scorer.needs_futures(); }) any.needs_futures = scorer.needs_futures();
  auto held = std::make_shared<S>(std::move(scorer));
  any.score = [held](const StateView& v) -> result<std::vector<double>> { return held->score(v); };
  return any;
}

/// Random: a uniform draw per candidate, keyed by the state and the candidate (the pipeline's bias check: 0.5).
struct RandomScorer {
  std::uint64_t seed = 12345;
  std::string name() const { return "random"; }
  bool needs_images() const { return false; }
  std::vector<double> score(const StateView& v) const;
};

/// The no-network supervisor's own scorer: where the candidate would close the gripper (its commanded motion from
/// the arm's telemetry; where the hand is, for a gripper closed already and kept closed) against where the left
/// camera sees the colour the instruction names for that arm (the supervisor's colour perception, back-projected
/// with the depth image). Minus the distance [m]; -1 for a candidate that never closes.
struct ReachScorer {
  std::string name() const { return "no-network reach"; }
  bool needs_images() const { return true; }
  std::vector<double> score(const StateView& v) const;
};

/// The policy's own value head: the value the server returned for each candidate. An error when it returned none
/// (the scripted stand-in has no value head; a Cosmos Policy server does).
struct PolicyValueScorer {
  std::string name() const { return "policy value"; }
  bool needs_images() const { return false; }
  result<std::vector<double>> score(const StateView& v) const;
};

/// Consistency-Consensus: how much each candidate's imagined future agrees with the mean imagined future of all
/// candidates, minus the mean squared difference of their frames' pixels (each channel in [0, 1]). An error when
/// the policy imagined no futures, or frames that do not match in number or size.
struct ConsistencyConsensusScorer {
  std::string name() const { return "consistency-consensus"; }
  bool needs_images() const { return false; }
  bool needs_futures() const { return true; }
  result<std::vector<double>> score(const StateView& v) const;
};

/// The VLM judge asked per candidate how likely it is to grasp, from images only: StateView::before, then the
/// candidate's imagined frames (as many as supervisor.max_images allows, the last ones), with the instruction; no
/// history, telemetry or lessons. One chat-completions request per candidate to supervisor.urls with
/// supervisor.model, answered {"p_grasp": p} with p in [0, 1]. An error for settings without a server or model, an
/// API key that would go over plain http to another machine, and (when scoring) a state without imagined futures
/// (a Cosmos Policy server's) or a reply that is not that object.
result<AnyCandidateScorer> vlm_grasp_scorer(const VlmSettings& vlm);

struct RankedCandidate {
  std::uint64_t seed = 0;
  bool grasped = false;        // the grasp predicate held at some step of its run
  std::vector<double> scores;  // one per scorer, in the experiment's order
};

/// One saved state and its candidates: a line of `ranking.jsonl`.
struct RankingState {
  EpisodeId id;
  Regime regime = Regime::normal;
  std::int64_t step = 0;  // the episode's steps at the state
  std::vector<RankedCandidate> candidates;
};

/// Usable: its candidates hold both a success and a failure (ranking is undefined otherwise).
bool usable(const RankingState& state);

struct ScorerAccuracy {
  std::string scorer;
  Regime regime = Regime::normal;
  int states = 0;  // saved in this regime
  int usable = 0;
  int pairs = 0;        // (successful, failed) pairs of the same state
  double accuracy = 0;  // the share of pairs ranked right, ties counting 1/2
  Interval interval;    // 95%, 1,000 bootstrap resamples over usable states (none with fewer than 2)
  bool has_interval() const noexcept { return usable >= 2; }
};

/// Pairwise ranking accuracy of scorer `index` over the states of one regime.
ScorerAccuracy pairwise_accuracy(const std::vector<RankingState>& states, std::size_t index, Regime regime,
                                 std::string scorer = {}, std::uint64_t seed = 12345);

struct RankingOptions {
  int candidates = 8;      // seeds per state
  int horizon_steps = 32;  // steps each candidate runs: with Cosmos's chunks (32 planned, 16 executed) its whole
                           // chunk, the executed part and the plan's continuation
  double near_m = 0.05;    // the oracle's reach for an attempted grasp (the post-failure states)
  std::vector<AnyCandidateScorer> scorers;  // empty: random and the no-network reach scorer, and with an HTTP +
                                            // NPZ server its value head
  std::string out;                          // the directory for ranking.jsonl (empty: run.out)
};

struct RankingRun {
  std::vector<std::string> scorers;
  std::vector<RankingState> states;
  int episodes = 0;
  int skipped_two_arm = 0;  // on a simulator service: episodes of a two-arm task (it drives one arm)
  std::string path;         // ranking.jsonl
};

/// Runs each episode with the policy alone, saves the states the two triggers pick, and from each restores the
/// world, draws `candidates` candidates (the stand-in copied and reseeded; a server asked once for that many, with
/// its values and imagined futures) and runs every candidate for `horizon_steps`, labelled by the grasp predicate;
/// each scorer scores the candidates before any runs. On the worlds of run_correction.
result<RankingRun> run_ranking(const EvalConfig& config, const std::vector<EpisodeId>& episodes,
                               const RankingOptions& options = {});

std::string to_json(const RankingState& state, const std::vector<std::string>& scorers);
/// Every line of a ranking.jsonl, and its scorers' names; "FILE:LINE: what" for the first malformed one.
result<RankingRun> read_ranking(const std::string& path);
/// The figure: per scorer, each regime's accuracy with its interval, usable states and pairs.
std::string render_ranking(const RankingRun& run);

}  // namespace spotter::eval
