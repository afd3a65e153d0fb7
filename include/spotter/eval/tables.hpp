#pragma once
// The paper's tables from result lines and their traces, with the intervals a reader can trust: Table 1's success
// (a Wilson interval on every rate; against the policy alone, the paired bootstrap and McNemar's exact test),
// Table 3's time and tokens, Table 5's judge calls and repairs (successful / failed), Detection = |E|/|I| and
// Correction = |C|/|E|, the screener as a failure detector against the policy alone's outcome (ROC-AUC over the
// maximum risk, TPR, TNR, balanced accuracy and detection time at the configured threshold), and a failure
// taxonomy from the judge's diagnoses. As text, Markdown or JSON.
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "spotter/eval/results.hpp"
#include "spotter/eval/stats.hpp"
#include "spotter/eval/summary.hpp"

namespace spotter::eval {

/// k of n, with its 95% Wilson interval (fractions).
struct Rate {
  int successes = 0, n = 0;
  Interval wilson{0, 1};
  double percent() const noexcept { return n > 0 ? 100.0 * successes / n : 0.0; }
};
Rate rate_of(int successes, int n);

/// An arm against the reference arm on the episodes both ran.
struct PairedFigures {
  int episodes = 0;
  double points = 0;          // success here minus there [percentage points]
  Interval bootstrap;         // 95% paired bootstrap over episodes [points]
  int resamples = 1000;       // drawn from the tables' seed
  int won = 0, lost = 0;      // discordant episodes: succeeded only here, only there
  double mcnemar_p = 1;       // exact, two-sided
  int rescued = 0;            // won with a repair
  int lost_after_repair = 0;  // lost with a repair
};

/// Means per episode over all, successful and failed episodes (0 where there are none).
struct Split {
  double all = 0, successful = 0, failed = 0;
};

struct ArmTables {
  Arm arm = Arm::spotter;
  Rate success;
  std::vector<std::pair<std::string, Rate>> by_family;  // Table 1's columns, in the tables' family order
  std::vector<std::pair<std::string, Rate>> by_task;    // tasks alphabetically
  std::optional<PairedFigures> paired;                  // against the reference (not for the reference itself)
  Split time_s, tokens, judge_calls, repairs;           // Tables 3 and 5
  // Detection and correction (supervised arms against the reference): I = episodes with a repair, E = those of I
  // the policy alone fails, C = those of E that succeed after exactly one repair.
  int intervened = 0, intervened_alone_failed = 0, corrected_by_one = 0;
  std::optional<Rate> detection, correction;
};

/// The screener of one arm as a detector of the policy alone's failures, on the rollout both arms share (until
/// the arm's first repair moves the robot). The label: the policy alone failed the episode.
struct DetectorFigures {
  Arm arm = Arm::spotter;
  int episodes = 0, failures = 0;  // paired episodes with a trace; of which the policy alone failed
  std::optional<double> auc;       // ROC-AUC of the maximum risk so far (ties 1/2)
  std::vector<RocPoint> roc;       // risk >= threshold, from the highest threshold down
  Rate tpr, tnr;                   // at the configured rules: a flag (risk >= τ, or a rule's flag) before the repair
  std::optional<double> balanced_accuracy;  // (TPR + TNR) / 2, with both classes present
  double detection_time = 1;  // mean over failures of the fraction of the alone episode's steps the robot had run
                              // when the first flag was raised (1 for an undetected failure)
};

/// One row of the failure taxonomy: what the judge diagnosed at its first intervention, per task and arm.
struct TaxonomyRow {
  std::string task;
  Arm arm = Arm::spotter;
  std::map<std::string, int> counts;  // failure kind -> episodes
};
/// The failure kind of a diagnosis, by its words: "wrong object", "slip", "no grasp", "stopped short", or "other".
std::string failure_kind(std::string_view diagnosis);

/// A trace that does not agree with its result line (or cannot be read): shown, never silently used.
struct TraceProblem {
  std::string episode;  // TASK:SEED:EPISODE arm
  std::string what;
};

struct Tables {
  std::vector<std::string> families;
  std::vector<ArmTables> arms;  // in arm order
  std::optional<Arm> reference;
  std::vector<DetectorFigures> detectors;  // arms that screened, paired with the reference
  std::vector<TaxonomyRow> taxonomy;
  std::vector<std::string> taxonomy_kinds;  // the columns, in a fixed order
  std::vector<TraceProblem> trace_problems;
  int traces_read = 0;
  int infra_failures = 0;
  std::uint64_t seed = 12345;
};

/// The tables; traces are read for the detector, the taxonomy and the agreement checks where a line names one.
/// The paired comparisons are against `reference` (default: the policy alone), when the lines hold that arm.
Tables make_tables(std::vector<LocatedLine> lines, const FamilyOf& family,
                   const std::vector<std::string>& family_order = {}, std::uint64_t seed = 12345,
                   std::optional<Arm> reference = std::nullopt);

/// One table as a title, a header and rows of cells (the first column left-aligned, the others numbers).
struct TableGrid {
  std::string title;
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  std::string note;
};
/// The tables in the order they are shown.
std::vector<TableGrid> table_grids(const Tables& tables);

std::string render_text(const Tables& tables);
std::string render_markdown(const Tables& tables);
std::string to_json(const Tables& tables);

}  // namespace spotter::eval
