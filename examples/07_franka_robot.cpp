// A Franka Research 3 driven by spotter's runtime through the ZeroMQ bridge of examples/franka/franka_bridge.hpp,
// with the adapter's safety layer (speed cap, workspace box, force limit, the bridge's watchdog, emergency stop).
//
//   spotter_franka --bridge tcp://172.16.0.2:5555      the arm (run your bridge next to libfranka first)
//   spotter_franka --fake                              a dry run against the loopback fake bridge (a test double)
//
// The motion is a stand-in policy that traces a 4 cm square in the horizontal plane at the start pose: check the
// plumbing, the limits and the stop path with it before you plug in a real policy (any spotter::Policy: e.g. the
// HTTP + NPZ client of spotter::policy, once your cameras fill the observation). Ctrl-C sends the emergency stop.
#include <fmt/format.h>

#include <atomic>
#include <csignal>
#include <cstring>
#include <string>

#include "franka/fake_bridge.hpp"
#include "franka/franka_env.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"

using namespace spotter;

namespace {

std::atomic<bool> interrupted{false};
extern "C" void on_interrupt(int) { interrupted.store(true); }

/// STAND-IN policy: a 4 cm square, one side per chunk of 20 steps (2 mm per step), gripper open.
struct SquarePolicy {
  int side = 0;
  task<result<ActionChunk>> infer(const Observation&, std::string_view) {
    constexpr double per_step = 0.002 / 0.05;  // 2 mm per step in units of the 5 cm action scale
    const double dx[4] = {per_step, 0, -per_step, 0}, dy[4] = {0, per_step, 0, -per_step};
    ActionChunk c;
    c.actions = Eigen::MatrixXd::Zero(20, 7);
    c.actions.col(0).setConstant(dx[side % 4]);
    c.actions.col(1).setConstant(dy[side % 4]);
    c.actions.col(6).setConstant(-1.0);
    c.execute_steps = 20;
    ++side;
    co_return c;
  }
};

}  // namespace

int main(int argc, char** argv) {
  std::string bridge = "tcp://172.16.0.2:5555";
  bool fake = false;
  int chunks = 8;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--bridge" && i + 1 < argc) {
      bridge = argv[++i];
    } else if (a == "--fake") {
      fake = true;
    } else if (a == "--chunks" && i + 1 < argc) {
      chunks = std::atoi(argv[++i]);
    } else {
      std::fprintf(stderr, "usage: spotter_franka [--bridge tcp://HOST:PORT | --fake] [--chunks N]\n");
      return 2;
    }
  }
  if (chunks < 1 || chunks > 1000) return std::fprintf(stderr, "--chunks must be 1..1000\n"), 2;
  std::optional<franka::FakeBridge> loopback;
  if (fake) bridge = loopback.emplace().endpoint();
  std::signal(SIGINT, on_interrupt);

  asio::io_context context;
  RealClock clock(context);
  franka::FrankaOptions options;
  options.bridge = bridge;
  franka::FrankaEnv<RealClock> env(clock, options);
  SquarePolicy policy;
  EpisodeConfig config;
  config.task_id = "FrankaSquare";
  config.instruction = "trace a square";
  config.step_budget = 20 * chunks;
  config.chunk_steps = 20;
  Trace trace;
  // The termination predicate doubles as the interrupt check: Ctrl-C ends the episode at the next boundary.
  auto outcome =
      run_to_completion(clock, run_episode(
                                   clock, Robot{env, policy}, [] { return interrupted.load(); }, config, trace));
  if (interrupted.load() || !outcome) (void)run_to_completion(clock, env.emergency_stop("operator interrupt"));
  if (!outcome) return std::fprintf(stderr, "spotter_franka: %s\n", outcome.error().describe().c_str()), 1;
  const auto& s = env.safety();
  std::printf("%s: %s (%s), %lld steps in %.2f s\n", bridge.c_str(),
              std::string(to_string(outcome->end_reason)).c_str(), outcome->end_detail.c_str(),
              static_cast<long long>(outcome->steps_used), to_seconds(clock.now()));
  std::printf("safety: %d steps speed-capped, %d clamped to the workspace, emergency stop: %s\n", s.speed_limited_steps,
              s.workspace_clamped_steps, s.emergency_stopped ? s.stop_reason.c_str() : "no");
  return outcome->end_reason == EndReason::budget_spent || outcome->end_reason == EndReason::terminated ? 0 : 1;
}
