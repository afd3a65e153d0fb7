// Scenario 1, chunk hand-off: the executor finishes a chunk -> the supervisor's screening coroutine starts.
// Measured inside run_episode (K = 1, W = 1, zero-cost adapters, RealClock), against the baselines.
#include "probes.hpp"

int main(int argc, char** argv) {
  using namespace spotter::bench;
  benchmark::RegisterBenchmark("framework/chunk_handoff",
                               [](benchmark::State& state) {
                                 measure_episode_latency(
                                     state,
                                     [](ProbeRig& rig) {
                                       rig.env.after_execute = &rig.probe;
                                       rig.screener.at_screen = &rig.probe;
                                     },
                                     400);
                               })
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
  return run_benchmarks(argc, argv);
}
