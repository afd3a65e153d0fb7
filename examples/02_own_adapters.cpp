// Plugging in your own adapters: any type with the right member coroutines models the concept.
// Here a toy robot and policy of our own; the screener, judge and repair executor are spotter's doubles.
#include <spotter/spotter.hpp>
#include <spotter/testing/doubles.hpp>

#include <cstdio>

// --8<-- [readme]
struct MyRobot {  // models spotter::Environment
  spotter::VirtualClock& clock;
  std::int64_t step = 0;
  spotter::task<spotter::result<spotter::Observation>> observe() {
    spotter::Observation o;
    o.step = step;
    co_return o;  // fill in camera images and arm states from your robot
  }
  spotter::task<spotter::result<spotter::ChunkRecord>> execute(const spotter::ActionChunk& chunk) {
    spotter::ChunkRecord record;
    record.first_step = step;
    co_await clock.sleep_for(spotter::steps_to_duration(chunk.execute_steps, 20.0));  // 20 Hz control
    record.end_step = step += chunk.execute_steps;
    co_return record;  // plus frames, telemetry, gripper events and boundary poses
  }
};
struct MyPolicy {  // models spotter::Policy
  spotter::task<spotter::result<spotter::ActionChunk>> infer(const spotter::Observation&, std::string_view) {
    co_return spotter::ActionChunk{Eigen::MatrixXd::Zero(32, 7), 16};  // call your policy server here
  }
};
// --8<-- [readme]

int main() {
  asio::io_context context;
  spotter::VirtualClock clock(context);
  MyRobot robot{clock};
  MyPolicy policy;
  spotter::testing::ScriptedScreener screener(clock);
  spotter::testing::ScriptedJudge judge(clock);
  spotter::testing::ScriptedRepairExecutor repairer(clock);
  spotter::Trace trace;
  const auto config = spotter::make_config({.task_id = "toy", .instruction = "do the task", .step_budget = 320});
  auto done = [&] { return robot.step >= 160; };  // your success check; the supervisor never sees it
  auto result = spotter::run_to_completion(
      clock, spotter::run_episode(clock, spotter::Robot{.env = robot, .policy = policy},
                                  spotter::Supervision{.screener = screener, .judge = judge, .repairer = repairer},
                                  done, config, trace));
  if (!result) return 1;
  std::printf("%s after %lld steps, %.1f s of robot time, %d screener calls\n",
              std::string(spotter::to_string(result->end_reason)).c_str(), static_cast<long long>(result->steps_used),
              result->summary.wall_s, result->summary.screen_calls);
  return result->end_reason == spotter::EndReason::terminated ? 0 : 1;
}
