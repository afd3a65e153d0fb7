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
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/usage.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/lessons/lesson.hpp"

namespace spotter::eval {

enum class SetPurpose { unspecified, learning, evaluation };

/// A set's purpose: the built-in evaluation sets (seed 500) and builtin:tabletop-learning (seed 195); a file says
/// it with a line "# purpose: learning" or "# purpose: evaluation".
result<SetPurpose> set_purpose(const std::string& name);

/// Refuses a set not marked for learning, and any episode whose task and environment seed (256 (seed + episode))
/// are those of an episode of an evaluation set: the built-in ones, and each of `evaluation_sets`.
result<void> check_learning_set(const EvalConfig& config, const std::string& name, const std::vector<EpisodeId>& set,
                                const std::vector<std::string>& evaluation_sets);

/// A built-in task's instruction ("" for another world's task: its lessons and exemplars get no instruction).
std::string builtin_instruction(const std::string& task);

struct LearnOptions {
  std::string set = "builtin:tabletop-learning";
  std::string out = "out/learn";              // trials/<choice>/ (results, resumable) and inbox/ (the drafts)
  std::vector<std::string> evaluation_sets;   // more sets whose episodes learning must not touch
  const std::atomic<bool>* stop = nullptr;    // set: no new episode (or drafting call) starts
  const std::atomic<bool>* cancel = nullptr;  // set: the episodes in flight are cancelled too
  Progress* progress = nullptr;
};

/// What a choice did to one task's episodes against the defaults.
struct ChoiceTally {
  std::string choice;  // the trial: a choice name, "!name" for one on by default
  std::string task;
  std::vector<std::string> rescued, lost;  // TASK:SEED:EPISODE
};

struct LearnReport {
  std::vector<ChoiceTally> tallies;  // the no-network judge's trials
  std::vector<std::string> drafts;   // the files written into the inbox
  // A VLM judge's learning: the episodes its supervision failed, run again told of the first attempt; of which
  // the retry succeeded; drafts refused (INBOX/rejected, each with why); episodes the judge found nothing general
  // in; drafting calls that failed (asked again by the next run); the drafting calls' tokens.
  std::vector<std::string> retried, rescued_by_retry, rejected, nothing_general, draft_failures;
  Usage draft_tokens;
  std::size_t infra_failures = 0;  // episodes a server cut short: the same command runs them again, then goes on
  bool interrupted = false;
};

/// Runs the trials (resuming those already written) and drafts the lessons. With supervisor.kind = "vlm" it is the
/// paper's reset-and-retry: the VLM judge supervises each episode; each one it failed runs again from the same
/// reset with the judge's briefing saying what happened the first time; then the judge is asked, for each retried
/// episode, for one general lesson from the two attempts (or none). The harness writes the lesson's evidence and
/// confidence, refuses a draft that names the scene, and validates it like a file.
result<LearnReport> learn(const EvalConfig& config, const LearnOptions& options);

/// A VLM judge's reply to a drafting call, as a lesson: its fields (JSON), with the harness's evidence and
/// confidence and the instruction's scope; refused, with every reason, when the validator refuses the file it
/// makes or it names the scene (a built-in task, the episode, a seed). Neither: the judge found nothing general.
struct LessonDraft {
  std::optional<lessons::Lesson> lesson;
  std::vector<std::string> problems;
};
LessonDraft read_lesson_draft(std::string_view reply, const std::string& instruction,
                              const lessons::Evidence& evidence);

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
