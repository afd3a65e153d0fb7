#pragma once
// The learning mode with a VLM judge (spotter/eval/learning.hpp says what it does).
#include <vector>

#include "spotter/eval/learning.hpp"

namespace spotter::eval {

/// `set` is the learning set, already checked against the evaluation sets.
result<LearnReport> learn_with_vlm_judge(const EvalConfig& config, const LearnOptions& options,
                                         const std::vector<EpisodeId>& set);

}  // namespace spotter::eval
