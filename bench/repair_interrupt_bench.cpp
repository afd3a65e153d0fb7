// Scenario 3, repair interrupt: the judge says "intervene" -> the executor is parked at its chunk boundary and
// the repair starts (the framework's part, beyond the chunk's own duration). K = 1 keeps the executor at a
// boundary when the verdict lands, so nothing but the framework lies between the two marks.
#include "probes.hpp"

int main(int argc, char** argv) {
  using namespace spotter::bench;
  benchmark::RegisterBenchmark("framework/repair_interrupt",
                               [](benchmark::State& state) {
                                 measure_episode_latency(
                                     state,
                                     [](ProbeRig& rig) {
                                       rig.config =
                                           spotter::make_config({.task_id = "bench",
                                                                 .instruction = "bench",
                                                                 .step_budget = 16 * 512,
                                                                 .context = spotter::ContextPreset::short_context});
                                       rig.config.lead_limit_chunks = 1;
                                       rig.config.screening_period_chunks = 1;
                                       rig.config.repair.max_interventions = 1'000'000;
                                       rig.screener.risk = 9;
                                       rig.judge.after_verdict = &rig.probe;
                                       rig.repairer.at_repair = &rig.probe;
                                     },
                                     200);
                               })
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
  return run_benchmarks(argc, argv);
}
