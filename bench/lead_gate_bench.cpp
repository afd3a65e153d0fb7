// Scenario 2, lead-gate resume: the supervisor checks a chunk -> the executor, blocked at the lead limit,
// starts the next one. Measured inside run_episode (K = 1, W = 1, zero-cost adapters), against the baselines.
#include "probes.hpp"

int main(int argc, char** argv) {
  using namespace spotter::bench;
  benchmark::RegisterBenchmark("framework/lead_gate_resume",
                               [](benchmark::State& state) {
                                 measure_episode_latency(
                                     state,
                                     [](ProbeRig& rig) {
                                       rig.screener.after_screen = &rig.probe;
                                       rig.env.at_observe = &rig.probe;
                                     },
                                     400);
                               })
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
  return run_benchmarks(argc, argv);
}
