#pragma once
// Test doubles for every adapter concept: scripted, deterministic, with service times on the clock.
// They are for unit tests, the benchmarks, and trying the runtime without a robot; they model nothing real.
#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/concepts.hpp"

namespace spotter::testing {

/// Environment test double: a chunk lasts its steps / control rate on the clock; the script decides the
/// gripper events of each chunk. The end effector moves 1 mm per step along x, so poses differ per chunk.
template <class C>
class ScriptedEnvironment {
 public:
  explicit ScriptedEnvironment(C& clock, double control_rate_hz = 20.0) : clock_(clock), rate_hz_(control_rate_hz) {}

  /// Gripper events for the n-th executed chunk (1-based count of execute() calls).
  std::function<std::vector<GripperEvent>(int call)> gripper_events = [](int) { return std::vector<GripperEvent>{}; };
  /// Fails the n-th execute() call when it returns true.
  std::function<bool(int call)> fail_execute = [](int) { return false; };

  task<result<Observation>> observe() {
    Observation observation;
    observation.step = steps_;
    observation.arms.push_back(arm_state());
    co_return observation;
  }

  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    const int call = ++execute_calls_;
    if (fail_execute(call)) co_return fail(errc::adapter_failure, "scripted environment failure");
    ChunkRecord record;
    record.start_pose.push_back(pose());
    record.first_step = steps_;
    co_await clock_.sleep_for(steps_to_duration(chunk.execute_steps, rate_hz_));
    steps_ += chunk.execute_steps;
    record.end_step = steps_;
    record.gripper_events = gripper_events(call);
    ArmTelemetry telemetry;
    telemetry.achieved_travel_m = 0.001 * chunk.execute_steps;
    telemetry.ee_pose_end = pose();
    record.arms.push_back(telemetry);
    record.end_pose.push_back(pose());
    co_return record;
  }

  task<result<std::vector<ArmState>>> servo(const ServoCommand&) {
    co_await clock_.sleep_for(steps_to_duration(1, rate_hz_));
    ++steps_;
    co_return std::vector<ArmState>{arm_state()};
  }

  std::int64_t steps() const noexcept { return steps_; }
  int execute_calls() const noexcept { return execute_calls_; }

 private:
  Eigen::Isometry3d pose() const {
    Eigen::Isometry3d p = Eigen::Isometry3d::Identity();
    p.translation() = Eigen::Vector3d(0.001 * static_cast<double>(steps_), 0, 0.2);
    return p;
  }
  ArmState arm_state() const {
    ArmState s;
    s.ee_pose = pose();
    s.aperture_mm = 40;
    return s;
  }
  C& clock_;
  double rate_hz_;
  std::int64_t steps_ = 0;
  int execute_calls_ = 0;
};

/// Policy test double: H x 7 zero actions, executes n, after a scripted inference time.
template <class C>
class ScriptedPolicy {
 public:
  ScriptedPolicy(C& clock, int horizon_steps, int execute_steps, duration inference_time = {})
      : clock_(clock), horizon_(horizon_steps), execute_(execute_steps), inference_time_(inference_time) {}

  std::function<bool(int call)> fail_infer = [](int) { return false; };

  task<result<ActionChunk>> infer(const Observation&, std::string_view) {
    const int call = ++calls_;
    if (inference_time_ > duration::zero()) co_await clock_.sleep_for(inference_time_);
    if (fail_infer(call)) co_return fail(errc::unavailable, "scripted policy failure");
    ActionChunk chunk;
    chunk.actions = Eigen::MatrixXd::Zero(horizon_, 7);
    chunk.execute_steps = execute_;
    co_return chunk;
  }
  int calls() const noexcept { return calls_; }

 private:
  C& clock_;
  int horizon_;
  int execute_;
  duration inference_time_;
  int calls_ = 0;
};

/// Screener test double: scripted latency and risk per call; records every window it saw.
template <class C>
class ScriptedScreener {
 public:
  explicit ScriptedScreener(C& clock) : clock_(clock) {}

  std::function<duration(int call)> latency = [](int) { return duration::zero(); };
  /// Risk for a window (0..10; any other value is an invalid score); default: 0.
  std::function<int(const Window&)> risk = [](const Window&) { return 0; };
  std::function<bool(int call)> fail_call = [](int) { return false; };

  task<result<Screening>> screen(const Window& window, const EpisodeView&) {
    const int call = ++calls_;
    windows.push_back(window);
    if (auto d = latency(call); d > duration::zero()) co_await clock_.sleep_for(d);
    if (fail_call(call)) co_return fail(errc::unavailable, "scripted screener failure");
    Screening s;
    s.risk = risk(window);
    s.reason = "scripted";
    s.usage.input_tokens = 100;
    s.usage.output_tokens = 10;
    co_return s;
  }

  std::vector<Window> windows;  // every window screened, in order
  int calls() const noexcept { return calls_; }

 private:
  C& clock_;
  int calls_ = 0;
};

/// Judge test double: scripted latency, decisions and reviews; records every input it saw.
template <class C>
class ScriptedJudge {
 public:
  explicit ScriptedJudge(C& clock) : clock_(clock) {}

  std::function<duration(int call)> latency = [](int) { return duration::zero(); };
  std::function<Decision(const JudgeInput&)> decide_fn = [](const JudgeInput& in) {
    Decision d;
    d.verdict = Verdict::ok;
    if (in.mode == JudgeMode::verification) d.expectation_check = ExpectationOutcome::held;
    return d;
  };
  std::function<Review(const ReviewInput&)> review_fn = [](const ReviewInput&) { return Review{}; };
  std::function<bool(int call)> fail_call = [](int) { return false; };

  task<result<Decision>> decide(const JudgeInput& input) {
    const int call = ++calls_;
    inputs.push_back(input);
    if (auto d = latency(call); d > duration::zero()) co_await clock_.sleep_for(d);
    if (fail_call(call)) co_return fail(errc::unavailable, "scripted judge failure");
    Decision decision = decide_fn(input);
    decision.usage.input_tokens = 1000;
    decision.usage.output_tokens = 100;
    co_return decision;
  }
  task<result<Review>> review(const ReviewInput& input) {
    const int call = ++calls_;
    ++reviews;
    if (auto d = latency(call); d > duration::zero()) co_await clock_.sleep_for(d);
    if (fail_call(call)) co_return fail(errc::unavailable, "scripted judge failure");
    co_return review_fn(input);
  }

  std::vector<JudgeInput> inputs;  // every decision/verification input, in order
  int reviews = 0;
  int calls() const noexcept { return calls_; }

 private:
  C& clock_;
  int calls_ = 0;
};

/// Repair executor test double: every motion primitive takes `steps_per_primitive` control steps on the clock,
/// one at a time, checking the end of the episode after each; act steps run policy chunks through the
/// context; hand_back ends the segment.
template <class C>
class ScriptedRepairExecutor {
 public:
  ScriptedRepairExecutor(C& clock, int steps_per_primitive = 10, double control_rate_hz = 20.0)
      : clock_(clock), steps_per_primitive_(steps_per_primitive), rate_hz_(control_rate_hz) {}

  task<result<SegmentReport>> execute(const Segment& segment, RepairContext& context) {
    ++segments;
    SegmentReport report;
    for (const Step& step : segment.steps) {
      if (std::holds_alternative<HandBack>(step.op)) {
        report.stop = StopReason::hand_back;
        co_return report;
      }
      if (const auto* act = std::get_if<Act>(&step.op)) {
        for (int i = 0; i < act->chunks; ++i) {
          auto chunk = co_await context.act_chunk();
          if (!chunk) break;
          report.act_chunks.push_back(*chunk);
          report.control_steps += (*chunk)->steps();
        }
      } else {
        for (int i = 0; i < steps_per_primitive_; ++i) {
          if (context.episode_should_end()) {
            report.stop = StopReason::episode_done;
            co_return report;
          }
          co_await clock_.sleep_for(steps_to_duration(1, rate_hz_));
          context.count_steps(1);
          ++report.control_steps;
        }
      }
      ++report.primitives_executed;
      report.log.push_back(std::string(op_name(step.op)));
      if (context.episode_should_end()) {
        report.stop = StopReason::episode_done;
        co_return report;
      }
      if (step.checkpoint) {
        report.stop = StopReason::checkpoint;
        co_return report;
      }
    }
    co_return report;
  }
  int segments = 0;

 private:
  C& clock_;
  int steps_per_primitive_;
  double rate_hz_;
};

/// A two-step plan used throughout the tests: lift, then hand back.
inline Segment lift_and_hand_back(double height_m = 0.05) {
  Segment segment;
  segment.steps.push_back(Step{Lift{height_m}});
  segment.steps.push_back(Step{HandBack{}});
  return segment;
}

}  // namespace spotter::testing
