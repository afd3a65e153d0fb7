#pragma once
// Result lines and the results directory. One JSON line per episode and arm, written whole with one write() and
// fsync'ed before the next episode starts, so a killed run loses at most the episodes in flight; the field names
// are the reference implementation's where they overlap (task, seed, episode, interventions, judge_calls,
// screened_windows, model_s, screen_s, stale_steps, stale_ivs). A manifest (config hash, set, shard, arms) is
// written first; a run with another config or set in the same directory is refused.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/usage.hpp"
#include "spotter/eval/arms.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter::eval {

struct ResultLine {
  std::string task;
  std::uint64_t seed = 0;
  std::uint64_t episode = 0;
  Arm arm = Arm::spotter;
  bool privileged = false;  // the arm read the simulator's state
  bool success = false;     // the task's success predicate at the end
  std::string end;          // EndReason: terminated, budget_spent, policy_failure, env_failure, ...
  std::string end_detail;
  std::int64_t steps = 0;        // every executed step, repairs included
  double wall_s = 0;             // episode time (robot time on the virtual clock)
  double sync_equivalent_s = 0;  // the estimate: as if every check had blocked execution (a labelled secondary)
  int interventions = 0;         // repairs started
  int judge_calls = 0;           // decision and verification calls (first attempts)
  int judge_attempts = 0;        // with re-asks after an invalid reply
  int http_attempts = 0;         // HTTP attempts to model servers, retries and failovers included
  int http_failures = 0;         // of which failed (a status other than 2xx, no response, an unreadable reply)
  int screened_windows = 0;
  double model_s = 0;             // time in judge calls (decisions, verifications, reviews)
  double screen_s = 0;            // time in screener calls
  std::int64_t stale_steps = 0;   // steps run beyond what the judge saw, summed over verdicts
  int stale_ivs = 0;              // interventions whose verdict came with stale steps
  Usage tokens;                   // as the servers counted them, over every attempt (failed and retried ones included)
  int unchecked_chunks = 0;       // chunks the episode ended before checking
  int inferences = 0;             // policy inferences (repairs' act steps included)
  double inference_s = 0;         // their time on the episode's clock: round trips for a policy server
  double inference_server_s = 0;  // of which the server reported as its own (0 when it reports none)
  SeamStats seams;                // where the policy's chunks met (absent from a line without seams)
  double seam_wait_s = 0;         // overlapped inference: the robot stood at seams waiting for a reply
  int chunks_discarded = 0;       // overlapped replies too late for their frozen prefix
  int speculative_calls = 0;      // judge calls on a first flag; of which `speculative_used` were used
  int speculative_used = 0;
  std::string trace;    // the trace file (relative to the results directory), if written
  std::string video;    // the video (relative to the results directory), if filmed (spotter run --video)
  std::string spotter;  // spotter's version
  std::string config;   // the config hash
  // Cut short by a server's transport (a simulator service, a policy server that went away or timed out), not by
  // the policy or the world: kept out of every rate, and run again by the same command (the rerun's line wins).
  bool infra_failure = false;

  EpisodeId id() const { return {task, seed, episode}; }
};

/// One line of JSON, without the newline.
std::string to_json(const ResultLine& line);
/// Reads one line; the message names what is wrong.
result<ResultLine> parse_result_line(std::string_view text);

struct ResultsFile {
  std::vector<ResultLine> lines;
  std::size_t complete_bytes = 0;    // the file's length up to its last complete line
  bool torn_tail = false;            // a partial last line (a write cut by a kill) was found and is ignored
  std::vector<std::string> skipped;  // lenient: the malformed lines, "FILE:LINE: what is wrong"
};
/// Reads a results file; a missing file is empty; a malformed complete line is an error naming the line (lenient:
/// skipped and listed).
result<ResultsFile> read_results(const std::string& path, bool lenient = false);

/// Appends lines durably: one write() per line, then fsync. A torn tail left by a killed run is cut off first.
class ResultsWriter {
 public:
  static result<ResultsWriter> open(const std::string& path, std::size_t keep_bytes);
  ResultsWriter(ResultsWriter&& other) noexcept;
  ResultsWriter& operator=(ResultsWriter&&) = delete;
  ~ResultsWriter();
  result<void> append(const ResultLine& line);

 private:
  ResultsWriter(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  int fd_ = -1;
  std::string path_;
};

struct Manifest {
  std::string spotter;
  std::string config_hash;
  std::string set;  // its name (a file or builtin:NAME)
  std::string set_hash;
  std::size_t episodes = 0;
  int shard_index = 0, shard_count = 1;
  std::vector<Arm> arms;
  std::vector<std::uint64_t> seeds;  // the set's distinct seeds, in order (for a reader; the set hash decides)
  std::vector<std::pair<std::string, std::string>> sections;  // the config's sections' hashes (config_section_hashes)
};
std::string to_json(const Manifest& manifest);
result<Manifest> parse_manifest(std::string_view text, const std::string& source);

/// Writes the manifest of a new directory, or checks a directory's manifest against this run (arms may be
/// added; the config, the set and the shard may not change).
result<void> claim_directory(const std::string& directory, const Manifest& manifest);

/// Written whole or not at all: a temporary file beside it, fsync'ed, renamed over the old one.
result<void> write_file_atomically(const std::string& path, std::string_view text);

/// A stable hash of a set's episodes (in order).
std::string set_hash(const std::vector<EpisodeId>& set);

}  // namespace spotter::eval
