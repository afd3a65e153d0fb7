// The runtime on its test doubles, in virtual time: the policy leads, a slow screener and a slower judge
// supervise beside it, a missed grasp is repaired, and the trace tells what happened when.
//
//   spotter_demo [--episodes N] [--trace FILE]
//
// Everything here is scripted (spotter/testing/doubles.hpp): it shows the scheduling, not a robot.
#include <spotter/codec/trace_jsonl.hpp>
#include <spotter/spotter.hpp>
#include <spotter/testing/doubles.hpp>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <string>
#include <string_view>

namespace {

using namespace spotter;
using Clock = VirtualClock;

struct Outcome {
  EpisodeResult result;
  Trace trace;
};

// One scripted episode: in some episodes the gripper closes on nothing at chunk `miss`.
Outcome run_one(bool supervise, int miss, std::uint32_t seed) {
  asio::io_context context;
  Clock clock(context);
  testing::ScriptedEnvironment env(clock);
  testing::ScriptedPolicy policy(clock, 32, 16, std::chrono::milliseconds(120));  // inference 120 ms
  testing::ScriptedScreener screener(clock);
  testing::ScriptedJudge judge(clock);
  testing::ScriptedRepairExecutor repairer(clock);
  std::mt19937 rng(seed);
  screener.latency = [&](int) { return from_seconds(std::uniform_real_distribution<double>(0.8, 1.6)(rng)); };
  judge.latency = [&](int) { return from_seconds(std::uniform_real_distribution<double>(4.0, 9.0)(rng)); };
  env.gripper_events = [miss](int call) {
    std::vector<GripperEvent> events;
    if (call == miss) events.push_back(GripperEvent{0, GripperEventKind::closed, 0.0, 0});
    return events;
  };
  screener.risk = [miss](const Window& w) {
    return miss > 0 && w.last_index() >= miss && w.first_index() <= miss + 1 ? 6 : 1;
  };
  judge.decide_fn = [](const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = ExpectationOutcome::held;
      return d;
    }
    d.verdict = Verdict::intervene;
    d.diagnosis = "the gripper closed on nothing";
    d.expectation = "the gripper holds the object (aperture above 20 mm) after the lift";
    d.plan.steps = {Step{Retreat{RetreatTarget::pregrasp_anchor}}, Step{SetGripper{GripperCommand::open}},
                    Step{Lift{0.05}}, Step{HandBack{}}};
    return d;
  };

  Outcome out;
  auto config = make_config(
      {.task_id = "PickLime", .instruction = "pick the lime and place it on the plate", .step_budget = 480});
  auto never = [] { return false; };
  const Robot robot{.env = env, .policy = policy};
  auto result = run_to_completion(
      clock, supervise ? run_episode(clock, robot, Supervision{screener, judge, repairer}, never, config, out.trace)
                       : run_episode(clock, robot, never, config, out.trace));
  if (!result) {
    std::fprintf(stderr, "episode failed to run: %s\n", result.error().describe().c_str());
    std::exit(1);
  }
  out.result = std::move(*result);
  return out;
}

void print_timeline(const Trace& trace, int episode) {
  std::printf("\nTimeline of episode %d (virtual seconds; P = policy loop, S = supervisor):\n", episode);
  for (const auto& e : trace.events()) {
    const bool policy_loop =
        e.kind == EventKind::execution || e.kind == EventKind::lead_pause || e.kind == EventKind::repair_pause;
    const bool supervisor = e.kind == EventKind::screening || e.kind == EventKind::judge_call ||
                            e.kind == EventKind::repair_segment || e.kind == EventKind::verdict ||
                            e.kind == EventKind::flag || e.kind == EventKind::judge_trigger ||
                            e.kind == EventKind::expectation || e.kind == EventKind::episode_end;
    if (!policy_loop && !supervisor) continue;
    std::string chunks = e.chunk_first == 0
                             ? ""
                             : (e.chunk_first == e.chunk_last
                                    ? "C" + std::to_string(e.chunk_first)
                                    : "C" + std::to_string(e.chunk_first) + "-C" + std::to_string(e.chunk_last));
    std::printf("  %6.2f-%6.2f  %s %-15s %-7s %s\n", to_seconds(e.start), to_seconds(e.end), policy_loop ? "P" : "S",
                std::string(to_string(e.kind)).c_str(), chunks.c_str(), e.detail.c_str());
  }
}

}  // namespace

int main(int argc, char** argv) {
  int episodes = 20;
  std::string trace_path = "spotter_demo_trace.jsonl";
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--episodes" && i + 1 < argc) {
      episodes = std::atoi(argv[++i]);
    } else if (arg == "--trace" && i + 1 < argc) {
      trace_path = argv[++i];
    } else {
      std::fprintf(stderr, "usage: %s [--episodes N] [--trace FILE]\n", argv[0]);
      return 2;
    }
  }
  if (episodes < 1) {
    std::fprintf(stderr, "--episodes must be at least 1\n");
    return 2;
  }
  std::printf("spotter %s runtime demo: %d scripted episodes, Cosmos-like chunks (16 steps at 20 Hz), K = 4\n",
              version_string, episodes);
  std::printf("(test doubles in virtual time; the MuJoCo world and real VLMs are separate components)\n");

  std::ofstream trace_file(trace_path);
  double alone_s = 0, async_s = 0, sync_s = 0, hidden_s = 0;
  int judge_calls = 0, repairs = 0, max_lead = 0;
  std::int64_t stale = 0;
  for (int episode = 0; episode < episodes; ++episode) {
    const int miss = episode % 3 == 0 ? 0 : 6 + episode % 5;  // two in three episodes miss a grasp
    const Outcome alone = run_one(false, miss, static_cast<std::uint32_t>(episode));
    const Outcome supervised = run_one(true, miss, static_cast<std::uint32_t>(episode));
    const auto& s = supervised.result.summary;
    alone_s += alone.result.summary.wall_s;
    async_s += s.wall_s;
    sync_s += s.sync_equivalent_s;
    hidden_s += s.hidden_supervision_s;
    judge_calls += s.judge_calls;
    repairs += s.repairs;
    max_lead = std::max(max_lead, s.max_lead);
    stale += s.stale_steps_total;
    write_jsonl(trace_file, supervised.trace, "demo:" + std::to_string(episode));
    if (episode == 1) print_timeline(supervised.trace, episode);
  }
  const double n = episodes;
  std::printf("\nPer episode (mean over %d):\n", episodes);
  std::printf("  %-34s %8.2f s\n", "policy alone", alone_s / n);
  std::printf("  %-34s %8.2f s\n", "Spotter, bounded async (K = 4)", async_s / n);
  std::printf("  %-34s %8.2f s\n", "Spotter, sync-equivalent", sync_s / n);
  std::printf("  %-34s %8.2f s\n", "supervision hidden by overlap", hidden_s / n);
  std::printf("  %-34s %8.2f\n", "judge calls", judge_calls / n);
  std::printf("  %-34s %8.2f\n", "repairs", repairs / n);
  std::printf("  %-34s %8.2f\n", "stale steps at verdicts", static_cast<double>(stale) / n);
  std::printf("  %-34s %8d (limit 4)\n", "largest lead i - j", max_lead);
  std::printf("\nTrace of every supervised episode: %s\n", trace_path.c_str());
  return max_lead <= 4 ? 0 : 1;
}
