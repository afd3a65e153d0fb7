#pragma once
// The learning mode with a VLM judge (spotter/eval/learning.hpp says what it does), and the trial both learning
// modes run.
#include <optional>
#include <string>
#include <vector>

#include "spotter/eval/learning.hpp"
#include "spotter/eval/results.hpp"

namespace spotter::eval {

/// One trial of the learning set in OUT/trials/NAME: its lines, or none when it was interrupted; `infra` counts the
/// episodes a server cut short (the same command runs them again).
struct Trial {
  std::optional<ResultsFile> file;
  std::size_t infra = 0;
  std::string dir;
};
result<Trial> run_trial(const EvalConfig& c, const std::vector<EpisodeId>& set, const LearnOptions& options,
                        const std::string& name);

/// `set` is the learning set, already checked against the evaluation sets.
result<LearnReport> learn_with_vlm_judge(const EvalConfig& config, const LearnOptions& options,
                                         const std::vector<EpisodeId>& set);

}  // namespace spotter::eval
