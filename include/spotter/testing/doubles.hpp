#pragma once
// Test doubles for every adapter concept: scripted, deterministic, with service times on the clock.
// They are for unit tests, the benchmarks, and trying the runtime without a robot; they model nothing real.
// Each takes any Clock (erased) and is compiled once in spotter::testing (src/testing/doubles.cpp).
#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/concepts.hpp"
#include "spotter/runtime/adapters.hpp"

namespace spotter::testing {

/// A clock of any type, held by a double (converts from any Clock, so a double is built from your clock).
class HeldClock {
 public:
  template <class C>
  HeldClock(C& clock) : clock_(std::make_shared<ClockRef<C>>(clock)) {}  // NOLINT(google-explicit-constructor)
  AnyClock& operator*() const noexcept { return *clock_; }
  AnyClock* operator->() const noexcept { return clock_.get(); }

 private:
  std::shared_ptr<AnyClock> clock_;
};

/// Environment test double: a chunk lasts its steps / control rate on the clock; the script decides the
/// gripper events of each chunk. The end effector moves 1 mm per step along x, so poses differ per chunk. A
/// chunk or servo step whose sleep is cancelled did not run (it throws, and no step is counted). It Holds.
class ScriptedEnvironment {
 public:
  explicit ScriptedEnvironment(HeldClock clock, double control_rate_hz = 20.0);

  /// Gripper events for the n-th executed chunk (1-based count of execute() calls); default: none.
  std::function<std::vector<GripperEvent>(int call)> gripper_events;
  /// Fails the n-th execute() call when it returns true; default: never.
  std::function<bool(int call)> fail_execute;

  task<result<Observation>> observe();
  task<result<ChunkRecord>> execute(const ActionChunk& chunk);
  task<result<std::vector<ArmState>>> servo(const ServoCommand& command);
  task<result<void>> hold();

  /// What the n-th hold() returns (it may throw); default: success.
  std::function<result<void>(int call)> hold_reply;
  /// Called as every execute() and servo() starts (e.g. to check that nothing moves after a cancellation).
  std::function<void()> on_motion;

  std::int64_t steps() const noexcept { return steps_; }
  int execute_calls() const noexcept { return execute_calls_; }
  int hold_calls() const noexcept { return hold_calls_; }

 private:
  Eigen::Isometry3d pose() const;
  ArmState arm_state() const;
  HeldClock clock_;
  double rate_hz_;
  std::int64_t steps_ = 0;
  int execute_calls_ = 0;
  int hold_calls_ = 0;
};

/// Policy test double: H x 7 zero actions, executes n, after a scripted inference time.
class ScriptedPolicy {
 public:
  ScriptedPolicy(HeldClock clock, int horizon_steps, int execute_steps, duration inference_time = {});

  std::function<bool(int call)> fail_infer;          // default: never
  std::function<duration(int call)> latency;         // the n-th call's inference time; default: the constructor's
  std::function<Eigen::MatrixXd(int call)> actions;  // the n-th call's H x 7 actions; default: zeros
  /// Conditions on a frozen prefix (InfersAfterPrefix) when true: its chunk's first rows are the prefix, and the
  /// prefix lengths it was given are kept in `prefix_steps`.
  bool takes_prefix = false;
  std::vector<int> prefix_steps;

  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction);
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix);
  bool conditions_on_prefix() const noexcept { return takes_prefix; }
  int calls() const noexcept { return calls_; }

 private:
  HeldClock clock_;
  int horizon_;
  int execute_;
  int calls_ = 0;
};

/// Screener test double: scripted latency and risk per call; records every window it saw.
class ScriptedScreener {
 public:
  explicit ScriptedScreener(HeldClock clock);

  std::function<duration(int call)> latency;  // default: none
  /// Risk for a window (0..10; any other value is an invalid score); default: 0.
  std::function<int(const Window&)> risk;
  std::function<bool(int call)> fail_call;  // default: never

  task<result<Screening>> screen(const Window& window, const EpisodeView& episode);

  std::vector<Window> windows;  // every window whose call returned (failed ones too, not cancelled ones), in order
  int calls() const noexcept { return calls_; }

 private:
  HeldClock clock_;
  int calls_ = 0;
};

/// Judge test double: scripted latency, decisions and reviews; records every input it saw.
class ScriptedJudge {
 public:
  explicit ScriptedJudge(HeldClock clock);

  std::function<duration(int call)> latency;  // default: none
  /// Default: ok, and in verification mode "the expectation held".
  std::function<Decision(const JudgeInput&)> decide_fn;
  std::function<Review(const ReviewInput&)> review_fn;  // default: fixed
  std::function<bool(int call)> fail_call;              // default: never

  task<result<Decision>> decide(const JudgeInput& input);
  task<result<Review>> review(const ReviewInput& input);

  std::vector<JudgeInput> inputs;  // every decision/verification input, in order
  int reviews = 0;
  int calls() const noexcept { return calls_; }

 private:
  HeldClock clock_;
  int calls_ = 0;
};

/// Repair executor test double: every motion primitive takes `steps_per_primitive` control steps on the clock,
/// one at a time, checking the end of the episode before each; act steps run policy chunks through the
/// context; hand_back ends the segment. A step whose sleep is cancelled did not run (it throws).
class ScriptedRepairExecutor {
 public:
  explicit ScriptedRepairExecutor(HeldClock clock, int steps_per_primitive = 10, double control_rate_hz = 20.0);

  task<result<SegmentReport>> execute(const Segment& segment, RepairContext& context);
  int segments = 0;
  std::int64_t control_steps = 0;   // every control step run, over all segments
  std::function<void()> on_motion;  // called as every control step starts

 private:
  HeldClock clock_;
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

static_assert(CartesianControl<ScriptedEnvironment> && Holds<ScriptedEnvironment> && Policy<ScriptedPolicy> &&
              Screener<ScriptedScreener> && Judge<ScriptedJudge> && RepairExecutor<ScriptedRepairExecutor>);

}  // namespace spotter::testing
