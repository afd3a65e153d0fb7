// The embedded evaluation from code, with spotter::eval: the config, the set and the arms as values, a run into a
// results directory (resumed if it exists), and the paper's tables. `spotter run --config configs/tabletop.toml`
// does the same from a file; this is for a team that drives evaluations from its own program.
//
//   spotter_tabletop_eval [OUT_DIR]
#include <spotter/eval/run.hpp>
#include <spotter/eval/summary.hpp>

#include <cstdio>

int main(int argc, char** argv) {
  using namespace spotter::eval;
  EvalConfig config;  // the defaults: the tabletop world, the scripted policy, the no-network supervisor
  config.run.arms = {Arm::alone_1x, Arm::alone, Arm::spotter};
  config.run.out = argc > 1 ? argv[1] : "out/tabletop-quick";
  auto set = load_set(config, "builtin:tabletop-quick");  // 2 episodes of each task
  if (!set) return std::fprintf(stderr, "%s\n", set.error().message.c_str()), 2;

  RunOptions options;
  options.set_name = "builtin:tabletop-quick";
  auto report = run_evaluation(config, *set, options);
  if (!report) return std::fprintf(stderr, "%s\n", report.error().message.c_str()), 2;
  if (report->failure) return std::fprintf(stderr, "%s\n", report->failure->message.c_str()), 1;

  auto lines = merge_results({report->results_path});
  if (!lines) return std::fprintf(stderr, "%s\n", lines.error().message.c_str()), 1;
  std::fputs(render(summarize_results(*lines, task_family, task_families())).c_str(), stdout);
  std::printf("\n%zu (episode, arm) pairs ran now, %zu were already in %s\n", report->ran, report->skipped,
              report->results_path.c_str());
  return 0;
}
