#pragma once
// The paper's tables from result lines: success per arm (by task family and over all), the paired difference to
// the policy alone with a 95% bootstrap interval over episodes, the episodes a repair rescued and lost, the time per
// episode, judge calls, repairs and tokens. Any number of result files merge, if they are of one config and no line
// is there twice.
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "spotter/eval/results.hpp"

namespace spotter::eval {

/// The family of a task, as the table groups them (e.g. "pick-and-place", "mechanism").
using FamilyOf = std::function<std::string(const std::string& task)>;

struct ArmFigures {
  Arm arm = Arm::spotter;
  int episodes = 0;
  std::vector<std::pair<std::string, double>> success_by_family;  // [%], families in the table's order
  double success = 0;                                             // [%]
  // Against the reference arm (the policy alone at the same budget), on the episodes both ran:
  std::optional<double> difference;                                 // [points]
  std::optional<double> difference_low, difference_high;            // 95% bootstrap interval [points]
  int rescued = 0;                                                  // succeeded here, failed alone, with a repair
  int lost = 0;                                                     // failed here, succeeded alone, with a repair
  double wall_s_all = 0, wall_s_successful = 0, wall_s_failed = 0;  // means [s]
  double sync_equivalent_s_all = 0;                                 // the estimate, labelled so
  double judge_calls = 0, repairs = 0;                              // per episode
  double tokens = 0;                                                // in + out, per episode
  int inferences = 0;                                               // policy inferences, all episodes
  double inference_ms = 0;                                          // mean per inference (a policy server's round trip)
  double inference_server_ms = 0;  // mean per inference of the server's own time (0: none reported)
};

struct Summary {
  std::vector<std::string> families;
  std::vector<ArmFigures> arms;  // in the order of `order`
  std::optional<Arm> reference;
  int infra_failures = 0;  // lines left out: cut short by a server (the same command reruns them)
};

/// Every line once per (episode, arm), one config: otherwise an error naming the file and the line. A line marked
/// infra_failure is replaced by a later line of the same (episode, arm): its rerun.
result<std::vector<ResultLine>> merge_results(const std::vector<std::string>& paths);

/// A result line and its results directory (where its trace is).
struct LocatedLine {
  ResultLine line;
  std::string directory;
};
/// merge_results(), each line with its directory. With `skipped`, malformed lines are listed there and skipped
/// instead of failing the merge.
result<std::vector<LocatedLine>> merge_located(const std::vector<std::string>& paths,
                                               std::vector<std::string>* skipped = nullptr);

/// The figures, whatever the order of the lines (shards merged in any order give the same figures); families in
/// `family_order`, then any others alphabetically; the bootstrap draws 1,000 resamples of episodes from `seed`.
Summary summarize_results(std::vector<ResultLine> lines, const FamilyOf& family,
                          const std::vector<std::string>& family_order = {}, std::uint64_t seed = 12345);

/// The tables as text, in the paper's layout.
std::string render(const Summary& summary);

}  // namespace spotter::eval
