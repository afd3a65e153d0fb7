// An emergency stop: an episode on the embedded MuJoCo world (its scripted policy, the no-network screener and
// judge) raced with `||` against SIGINT and a watchdog timer. Whichever comes first cancels the episode through
// Asio's per-operation cancellation: the policy loop stops at its next await, the supervisor's calls in flight
// are cancelled and awaited, the arms are servo-held (TabletopEnv::hold()), and the trace is closed.
//
//   spotter_estop [--watchdog-s S] [--task ID] [--seed S] [--episode N] [--trace FILE]
//   (Ctrl-C stops it at once; exit 130 then. The watchdog's stop and the episode's own end exit 0.)
#include <spotter/backends/heuristic/tabletop_supervisor.hpp>
#include <spotter/backends/policy/scripted_tabletop_policy.hpp>
#include <spotter/backends/sim/tabletop_env.hpp>
#include <spotter/codec/trace_jsonl.hpp>
#include <spotter/primitives/executor.hpp>
#include <spotter/spotter.hpp>

#include <asio/experimental/awaitable_operators.hpp>
#include <asio/signal_set.hpp>
#include <asio/steady_timer.hpp>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <optional>
#include <string>
#include <string_view>

using namespace spotter;
using namespace asio::experimental::awaitable_operators;

int main(int argc, char** argv) {
  double watchdog_s = 30;
  std::string task_id = "PickLimeToPlate", trace_path = "estop_trace.jsonl";
  std::uint64_t seed = 500, episode = 0;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    const bool has_value = i + 1 < argc;
    if (arg == "--watchdog-s" && has_value)
      watchdog_s = std::atof(argv[++i]);
    else if (arg == "--task" && has_value)
      task_id = argv[++i];
    else if (arg == "--seed" && has_value)
      seed = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--episode" && has_value)
      episode = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--trace" && has_value)
      trace_path = argv[++i];
    else
      return std::fprintf(stderr, "usage: %s [--watchdog-s S] [--task ID] [--seed S] [--episode N] [--trace FILE]\n",
                          argv[0]),
             2;
  }
  if (!(watchdog_s > 0)) return std::fprintf(stderr, "--watchdog-s must be positive\n"), 2;

  asio::io_context context;
  asio::signal_set interrupt(context, SIGINT);  // first: a Ctrl-C while the world loads is queued, not fatal
  auto spec = sim::find_task(task_id);
  if (!spec) return std::fprintf(stderr, "%s\n", spec.error().message.c_str()), 2;
  const std::uint64_t env_seed = sim::environment_seed(seed, episode);
  auto world = sim::TabletopWorld::create(*spec, env_seed);
  if (!world) return std::fprintf(stderr, "%s\n", world.error().describe().c_str()), 1;
  RealClock clock(context);
  asio::thread_pool physics(1);                              // physics and rendering (one GL thread)
  sim::TabletopEnv<RealClock> env(**world, clock, physics);  // paced at the robot's 20 Hz
  policy::FailureRates rates;  // the stand-in misses its grasps: the supervisor repairs, and the episode runs long
  rates.missed_grasp = 1.0;
  rates.retry_by_chance = 0.0;
  policy::ScriptedTabletopPolicy policy(**world, env_seed + 7, 32, 16, rates);
  heuristic::TelemetryScreener screener;
  heuristic::VisionJudge judge;
  PrimitiveExecutor<sim::TabletopEnv<RealClock>> executor(env, sim::executor_limits(*spec));
  sim::TabletopOracle oracle(**world);
  const auto config = make_config({.task_id = spec->id,
                                   .instruction = spec->instruction,
                                   .step_budget = static_cast<std::int64_t>(spec->official_steps * 1.8)});
  Trace trace;
  asio::steady_timer watchdog(context, from_seconds(watchdog_s));
  std::printf("%s:%llu:%llu, watchdog %.1f s (Ctrl-C stops it sooner)\n", spec->id.c_str(),
              static_cast<unsigned long long>(seed), static_cast<unsigned long long>(episode), watchdog_s);

  // `||` keeps only the winner's value, so the episode hands its result out itself.
  std::optional<EpisodeResult> result;
  auto done = [&] { return oracle.task_succeeded(); };
  auto supervised_episode = [&]() -> task<void> {
    auto run = run_episode(clock, Robot{env, policy}, Supervision{screener, judge, executor}, done, config, trace);
    result = co_await std::move(run);
  };
  auto race = [&]() -> task<std::size_t> {
    auto winner = co_await (supervised_episode() || interrupt.async_wait(asio::use_awaitable) ||
                            watchdog.async_wait(asio::use_awaitable));
    co_return winner.index();
  };
  auto winner = run_to_completion(clock, race());
  if (!winner || !result) return std::fprintf(stderr, "the episode did not complete\n"), 1;

  const char* stopped_by = *winner == 0 ? "the episode's own end" : *winner == 1 ? "SIGINT" : "the watchdog";
  std::printf("stopped by %s after %.2f s\n", stopped_by, result->summary.wall_s);
  std::printf("episode: %s (%s), %lld steps, %d repairs, %d supervisor calls cancelled, unchecked chunks %zu\n",
              std::string(to_string(result->end_reason)).c_str(), result->end_detail.c_str(),
              static_cast<long long>(result->steps_used), result->summary.repairs, result->summary.cancelled_calls,
              result->unchecked_chunks.size());
  for (const TraceEvent& e : trace.events())
    if (e.kind == EventKind::hold)
      std::printf("hold: %s (hold() called %s)\n", e.detail.c_str(), env.holds() == 1 ? "once" : "more than once");
  if (env.holds() == 0) std::printf("hold: not needed, the episode was not cancelled\n");
  const ArmState arm = (**world).arm(0);
  std::printf("arm 0 held at (%.3f, %.3f, %.3f) m, gripper %.0f mm; task success: %s\n", arm.ee_pose.translation().x(),
              arm.ee_pose.translation().y(), arm.ee_pose.translation().z(), arm.aperture_mm,
              oracle.task_succeeded() ? "yes" : "no");
  std::ofstream out(trace_path);
  write_jsonl(out, trace, fmt::format("{}:{}:{}", spec->id, seed, episode));
  std::printf("trace: %s (%zu events, the last %s)\n", trace_path.c_str(), trace.events().size(),
              std::string(to_string(trace.events().back().kind)).c_str());
  return *winner == 1 ? 130 : 0;
}
