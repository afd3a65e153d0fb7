#pragma once
// Zero-cost adapters that timestamp the moments the scheduling benchmarks measure between. They do no work
// and never sleep, so what is measured is the framework's own path.
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <vector>

#include "baselines.hpp"
#ifdef SPOTTER_CALLGRIND_PROBE
#include <valgrind/callgrind.h>
#endif
#include "spotter/concepts.hpp"
#include "spotter/testing/doubles.hpp"

namespace spotter::bench {

using steady = std::chrono::steady_clock;

/// Latencies between two marks, in nanoseconds. Built with -DSPOTTER_CALLGRIND_PROBE, the marks also switch
/// callgrind's collection on and off, so `valgrind --tool=callgrind --collect-atstart=no` counts exactly the
/// instructions between them (scripts/bench.sh --instructions).
struct Probe {
  steady::time_point mark{};
  std::vector<double> samples_ns;
  /// Ends an interval that will never be stopped (the episode is ending): it is not counted.
  void abandon() {
#ifdef SPOTTER_CALLGRIND_PROBE
    if (mark != steady::time_point{}) CALLGRIND_TOGGLE_COLLECT;
#endif
    mark = {};
  }
  void start() {
#ifdef SPOTTER_CALLGRIND_PROBE
    if (mark == steady::time_point{}) CALLGRIND_TOGGLE_COLLECT;
#endif
    mark = steady::now();
  }
  void stop() {
    if (mark != steady::time_point{}) {
      samples_ns.push_back(std::chrono::duration<double, std::nano>(steady::now() - mark).count());
#ifdef SPOTTER_CALLGRIND_PROBE
      CALLGRIND_TOGGLE_COLLECT;
      ++collected.framework;
#endif
    }
    mark = {};
  }
  /// The median sample: one hand-off's typical cost, robust to the rare page fault or vector growth.
  double median_ns() const {
    if (samples_ns.empty()) return 0;
    std::vector<double> sorted = samples_ns;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2), sorted.end());
    return sorted[sorted.size() / 2];
  }
};

/// Environment that executes instantly; optionally attaches `frames` shared (never copied) camera frames.
struct InstantEnvironment {
  Probe* after_execute = nullptr;  // started when a chunk completes
  Probe* at_observe = nullptr;     // stopped when the next chunk starts
  std::vector<Frame> frames;       // attached to every record (shared pixel buffers)
  std::int64_t steps = 0;

  task<result<Observation>> observe() {
    if (at_observe) at_observe->stop();
    Observation o;
    o.step = steps;
    o.arms.resize(1);
    co_return o;
  }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    ChunkRecord r;
    r.first_step = steps;
    steps += chunk.execute_steps;
    r.end_step = steps;
    r.frames = frames;
    r.arms.resize(1);
    r.start_pose.resize(1);
    r.end_pose.resize(1);
    if (after_execute) after_execute->start();
    co_return r;
  }
  task<result<std::vector<ArmState>>> servo(const ServoCommand&) { co_return std::vector<ArmState>(1); }
};

/// A policy whose chunk is built once and copied (an Eigen matrix of 32 x 7).
struct InstantPolicy {
  ActionChunk chunk{Eigen::MatrixXd::Zero(32, 7), 16};
  task<result<ActionChunk>> infer(const Observation&, std::string_view) { co_return chunk; }
};

struct InstantScreener {
  Probe* at_screen = nullptr;     // stopped when screening starts
  Probe* after_screen = nullptr;  // started when screening returns
  int risk = 0;
  task<result<Screening>> screen(const Window&, const EpisodeView&) {
    if (at_screen) at_screen->stop();
    if (after_screen) after_screen->start();
    co_return Screening{risk, {}, {}};
  }
};

struct InstantJudge {
  Probe* after_verdict = nullptr;  // started when an intervene verdict is returned
  task<result<Decision>> decide(const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = ExpectationOutcome::held;
      co_return d;
    }
    d.verdict = Verdict::intervene;
    d.expectation = "held";
    d.plan.steps = {Step{Lift{0.01}}};
    if (after_verdict) after_verdict->start();
    co_return d;
  }
  task<result<Review>> review(const ReviewInput&) { co_return Review{}; }
};

struct InstantRepairer {
  Probe* at_repair = nullptr;  // stopped when the repair starts
  task<result<SegmentReport>> execute(const Segment&, RepairContext&) {
    if (at_repair) at_repair->stop();
    SegmentReport r;
    r.stop = StopReason::hand_back;
    co_return r;
  }
};

}  // namespace spotter::bench

#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"

namespace spotter::bench {

/// The zero-cost adapters of one measured episode; `wire` connects the probe to two of them.
struct ProbeRig {
  Probe probe;
  InstantEnvironment env;
  InstantPolicy policy;
  InstantScreener screener;
  InstantJudge judge;
  InstantRepairer repairer;
  EpisodeConfig config = make_config({.task_id = "bench", .instruction = "bench", .step_budget = 16 * 512});
  std::int64_t end_step = 16 * 500;  // the episode ends here (the termination predicate), before its budget
};

/// The p-th percentile (0..100) of samples [ns].
inline double percentile(std::vector<double> samples, double p) {
  if (samples.empty()) return 0;
  const auto k = static_cast<std::size_t>(p / 100.0 * static_cast<double>(samples.size() - 1));
  std::nth_element(samples.begin(), samples.begin() + static_cast<std::ptrdiff_t>(k), samples.end());
  return samples[k];
}
inline void report_percentiles(benchmark::State& state, const std::vector<double>& samples) {
  state.counters["p50_ns"] = percentile(samples, 50);
  state.counters["p99_ns"] = percentile(samples, 99);
}

/// Runs one episode of 500 chunks on a RealClock (K = 1, W = 1 unless `wire` changes them) and reports the median
/// latency between the probe's marks as the iteration time, with the p50 and p99 over every sample of the run.
template <class Wire>
void measure_episode_latency(benchmark::State& state, Wire wire, std::size_t min_samples) {
  std::vector<double> all;
  for (auto _ : state) {
    asio::io_context context;
    RealClock clock(context);
    ProbeRig rig;
    rig.config.lead_limit_chunks = 1;
    rig.config.screening_period_chunks = 1;
    wire(rig);
    Trace trace;
    auto done = [&rig] {
      if (rig.env.steps < rig.end_step) return false;
      rig.probe.abandon();  // an interval the episode's end cuts off is not a sample
      return true;
    };
    auto result = run_to_completion(
        clock, run_episode(clock, Robot{rig.env, rig.policy}, Supervision{rig.screener, rig.judge, rig.repairer}, done,
                           rig.config, trace));
    if (!result || rig.probe.samples_ns.size() < min_samples) {
      state.SkipWithError("the episode did not produce enough samples");
      break;
    }
    state.SetIterationTime(rig.probe.median_ns() * 1e-9);
    all.insert(all.end(), rig.probe.samples_ns.begin(), rig.probe.samples_ns.end());
  }
  report_percentiles(state, all);
}

inline int run_benchmarks(int argc, char** argv) {
  register_baselines();
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}

}  // namespace spotter::bench
