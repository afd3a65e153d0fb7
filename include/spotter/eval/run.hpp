#pragma once
// Running an evaluation: every (episode, arm) of a set that the results directory does not hold yet, L at a time,
// each on its own world (and GL context), writing one durable line per pair as it ends. Results do not depend on
// L. With the no-network supervisor every episode runs on its own virtual clock (lanes are threads); with VLM
// servers episodes run in real time on one io_context (lanes are coroutines sharing one HTTP client and replica
// pool). A stop request (SIGINT, SIGTERM) lets the episodes in flight finish and be written, and starts no more.
#include <atomic>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/results.hpp"

namespace spotter::eval {

/// Progress as lines end (called from the lane that wrote the line, under the run's lock).
struct Progress {
  virtual ~Progress() = default;
  /// Before the first episode: the episodes selected, the arms, and the lines a resumed directory already holds.
  virtual void started(std::size_t episodes, const std::vector<Arm>& arms, const std::vector<ResultLine>& done) = 0;
  virtual void finished(const ResultLine& line) = 0;
  virtual void stopping() = 0;
};

struct RunOptions {
  int shard_index = 0, shard_count = 1;        // the set given is already this shard
  std::string set_name;                        // for the manifest
  std::optional<std::vector<EpisodeId>> only;  // run only these episodes of the set (the manifest keeps the set)
  const std::atomic<bool>* stop = nullptr;     // set: no new episode starts; those in flight finish and are written
  const std::atomic<bool>* cancel = nullptr;   // set: those in flight are cancelled at once and not written (rerun)
  Progress* progress = nullptr;
  bool write_traces = true;  // one JSONL trace per (episode, arm) under traces/
  bool videos = false;       // one MP4 per (episode, arm) under videos/ (the embedded world's left camera)
};

struct RunReport {
  std::size_t ran = 0, skipped = 0, total = 0;  // (episode, arm) pairs: written now, already there, in the selection
  std::size_t infra_failures = 0;               // of those written now, cut short by a server: the same run reruns them
  std::size_t cancelled = 0;                    // episodes in flight cancelled (cancel, run.deadline_s): not written
  bool deadline_passed = false;                 // run.deadline_s ended the run
  bool interrupted = false;                     // stopped by a request before every pair was written
  std::optional<error> failure;                 // an episode or a write failed: the run stopped (lines kept)
  std::string results_path;
};

/// Checks every task of a set against the world (names the first unknown one).
result<void> check_tasks(const EvalConfig& config, const std::vector<EpisodeId>& set);
/// A built-in set ("builtin:tabletop-quick", "builtin:tabletop-full") or a file of TASK:SEED:EPISODE lines.
result<std::vector<EpisodeId>> load_set(const EvalConfig& config, const std::string& name);
/// The task family for the summary ("pick-and-place", "mechanism", "bimanual"), and the table's order of them.
std::string task_family(const std::string& task);
const std::vector<std::string>& task_families();

/// Asks every configured server for a one-token answer before the first episode; a missing or misconfigured one is
/// named with its URL (credentials and queries left out), never with the key. `warnings` receives one line per
/// server that would get the key over plain http from another machine.
result<void> preflight(const EvalConfig& config, std::vector<std::string>* warnings = nullptr);

/// Runs what the results directory does not hold yet. An error is a problem found before any episode ran (a path,
/// a directory of another config); a failure while running is the report's `failure`.
result<RunReport> run_evaluation(const EvalConfig& config, const std::vector<EpisodeId>& set,
                                 const RunOptions& options);

}  // namespace spotter::eval
