// The test doubles' coroutines, compiled once (testing/doubles.hpp says what each does).
#include "spotter/testing/doubles.hpp"

namespace spotter::testing {

ScriptedEnvironment::ScriptedEnvironment(HeldClock clock, double control_rate_hz)
    : gripper_events([](int) { return std::vector<GripperEvent>{}; }),
      fail_execute([](int) { return false; }),
      hold_reply([](int) { return ok(); }),
      on_motion([] {}),
      clock_(std::move(clock)),
      rate_hz_(control_rate_hz) {}

ScriptedPolicy::ScriptedPolicy(HeldClock clock, int horizon_steps, int execute_steps, duration inference_time)
    : fail_infer([](int) { return false; }),
      latency([inference_time](int) { return inference_time; }),
      clock_(std::move(clock)),
      horizon_(horizon_steps),
      execute_(execute_steps) {}

ScriptedScreener::ScriptedScreener(HeldClock clock)
    : latency([](int) { return duration::zero(); }),
      risk([](const Window&) { return 0; }),
      fail_call([](int) { return false; }),
      clock_(std::move(clock)) {}

ScriptedJudge::ScriptedJudge(HeldClock clock)
    : latency([](int) { return duration::zero(); }),
      decide_fn([](const JudgeInput& in) {
        Decision d;
        d.verdict = Verdict::ok;
        if (in.mode == JudgeMode::verification) d.expectation_check = ExpectationOutcome::held;
        return d;
      }),
      review_fn([](const ReviewInput&) { return Review{}; }),
      fail_call([](int) { return false; }),
      clock_(std::move(clock)) {}

ScriptedRepairExecutor::ScriptedRepairExecutor(HeldClock clock, int steps_per_primitive, double control_rate_hz)
    : on_motion([] {}),
      clock_(std::move(clock)),
      steps_per_primitive_(steps_per_primitive),
      rate_hz_(control_rate_hz) {}

task<result<Observation>> ScriptedEnvironment::observe() {
  Observation observation;
  observation.step = steps_;
  observation.arms.push_back(arm_state());
  co_return observation;
}

task<result<ChunkRecord>> ScriptedEnvironment::execute(const ActionChunk& chunk) {
  const int call = ++execute_calls_;
  on_motion();
  if (fail_execute(call)) co_return fail(errc::adapter_failure, "scripted environment failure");
  ChunkRecord record;
  record.start_pose.push_back(pose());
  record.first_step = steps_;
  co_await clock_->sleep_for(steps_to_duration(chunk.execute_steps, rate_hz_));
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

task<result<std::vector<ArmState>>> ScriptedEnvironment::servo(const ServoCommand&) {
  on_motion();
  co_await clock_->sleep_for(steps_to_duration(1, rate_hz_));
  ++steps_;
  co_return std::vector<ArmState>{arm_state()};
}

task<result<void>> ScriptedEnvironment::hold() { co_return hold_reply(++hold_calls_); }

Eigen::Isometry3d ScriptedEnvironment::pose() const {
  Eigen::Isometry3d p = Eigen::Isometry3d::Identity();
  p.translation() = Eigen::Vector3d(0.001 * static_cast<double>(steps_), 0, 0.2);
  return p;
}

ArmState ScriptedEnvironment::arm_state() const {
  ArmState s;
  s.ee_pose = pose();
  s.aperture_mm = 40;
  return s;
}

task<result<ActionChunk>> ScriptedPolicy::infer(const Observation&, std::string_view) {
  const int call = ++calls_;
  if (const duration d = latency(call); d > duration::zero()) co_await clock_->sleep_for(d);
  if (fail_infer(call)) co_return fail(errc::unavailable, "scripted policy failure");
  ActionChunk chunk;
  chunk.actions = actions ? actions(call) : Eigen::MatrixXd::Zero(horizon_, 7);
  chunk.execute_steps = execute_;
  co_return chunk;
}

task<result<ActionChunk>> ScriptedPolicy::infer(const Observation& observation, std::string_view instruction,
                                                const ActionPrefix& prefix) {
  prefix_steps.push_back(prefix.delay_steps());
  auto chunk = co_await infer(observation, instruction);
  if (!chunk) co_return chunk;
  const auto rows = std::min<Eigen::Index>(prefix.actions.rows(), chunk->actions.rows());
  const auto cols = std::min<Eigen::Index>(prefix.actions.cols(), chunk->actions.cols());
  chunk->actions.topLeftCorner(rows, cols) = prefix.actions.topLeftCorner(rows, cols);  // it continues from them
  co_return chunk;
}

task<result<Screening>> ScriptedScreener::screen(const Window& window, const EpisodeView&) {
  const int call = ++calls_;
  if (auto d = latency(call); d > duration::zero()) co_await clock_->sleep_for(d);
  windows.push_back(window);
  if (fail_call(call)) co_return fail(errc::unavailable, "scripted screener failure");
  Screening s;
  s.risk = risk(window);
  s.reason = "scripted";
  s.usage.input_tokens = 100;
  s.usage.output_tokens = 10;
  co_return s;
}

task<result<Decision>> ScriptedJudge::decide(const JudgeInput& input) {
  const int call = ++calls_;
  inputs.push_back(input);
  if (auto d = latency(call); d > duration::zero()) co_await clock_->sleep_for(d);
  if (fail_call(call)) co_return fail(errc::unavailable, "scripted judge failure");
  Decision decision = decide_fn(input);
  decision.usage.input_tokens = 1000;
  decision.usage.output_tokens = 100;
  co_return decision;
}

task<result<Review>> ScriptedJudge::review(const ReviewInput& input) {
  const int call = ++calls_;
  ++reviews;
  if (auto d = latency(call); d > duration::zero()) co_await clock_->sleep_for(d);
  if (fail_call(call)) co_return fail(errc::unavailable, "scripted judge failure");
  co_return review_fn(input);
}

task<result<SegmentReport>> ScriptedRepairExecutor::execute(const Segment& segment, RepairContext& context) {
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
        on_motion();
        co_await clock_->sleep_for(steps_to_duration(1, rate_hz_));
        context.count_steps(1);
        ++report.control_steps;
        ++control_steps;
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

}  // namespace spotter::testing
