#pragma once
// The learning mode and the lessons' life cycle. Only learning may reset the simulator and let the judge retry:
// `spotter learn` runs every episode of a learning set once with the no-network judge's defaults and once per
// choice it can make (each a fresh episode from the same reset), and drafts a lesson into an inbox wherever a choice
// rescued more episodes of a task than it lost (or lost more than it rescued). It refuses any set that is not marked
// for learning or that shares an environment seed with an evaluation episode of the same task. `spotter lessons
// merge` merges corroborating drafts (their evidence joined, their confidence raised by the ladder) into a review
// folder and moves conflicting ones aside; a person reads the review folder and `spotter lessons publish` copies it
// into the library, which evaluations read frozen.
#include <atomic>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/run.hpp"

namespace spotter::eval {

enum class SetPurpose { unspecified, learning, evaluation };

/// A set's purpose: the built-in evaluation sets (seed 500) and builtin:tabletop-learning (seed 195); a file says
/// it with a line "# purpose: learning" or "# purpose: evaluation".
result<SetPurpose> set_purpose(const std::string& name);

/// Refuses a set not marked for learning, and any episode whose task and environment seed (256 (seed + episode))
/// are those of an episode of an evaluation set: the built-in ones, and each of `evaluation_sets`.
result<void> check_learning_set(const EvalConfig& config, const std::string& name, const std::vector<EpisodeId>& set,
                                const std::vector<std::string>& evaluation_sets);

struct LearnOptions {
  std::string set = "builtin:tabletop-learning";
  std::string out = "out/learn";             // trials/<choice>/ (results, resumable) and inbox/ (the drafts)
  std::vector<std::string> evaluation_sets;  // more sets whose episodes learning must not touch
  const std::atomic<bool>* stop = nullptr;
  Progress* progress = nullptr;
};

/// What a choice did to one task's episodes against the defaults.
struct ChoiceTally {
  std::string choice;  // the trial: a choice name, "!name" for one on by default
  std::string task;
  std::vector<std::string> rescued, lost;  // TASK:SEED:EPISODE
};

struct LearnReport {
  std::vector<ChoiceTally> tallies;
  std::vector<std::string> drafts;  // the files written into the inbox
  bool interrupted = false;
};

/// Runs the trials (resuming those already written) and drafts the lessons.
result<LearnReport> learn(const EvalConfig& config, const LearnOptions& options);

struct MergeReport {
  std::vector<std::string> merged;     // lessons written into INBOX/review
  std::vector<std::string> conflicts;  // drafts moved into INBOX/conflicts, each with why
  std::vector<std::string> problems;   // invalid drafts (left where they are)
};
/// Merges the drafts of `inbox` with the published `library`: drafts of one id (and that id's published lesson)
/// corroborate when they make the same choice of the same kind; drafts that disagree, or whose choices undo each
/// other under the same conditions, conflict. Merged drafts move into INBOX/merged.
result<MergeReport> merge_lessons(const std::string& inbox, const std::string& library);
/// Validates every lesson of `review` and copies them into `library` (made if missing), then removes them.
result<std::vector<std::string>> publish_lessons(const std::string& review, const std::string& library);

}  // namespace spotter::eval
