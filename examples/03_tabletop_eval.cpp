// The embedded evaluation: a MuJoCo tabletop world, a scripted policy that fails like a real one, and the
// no-network supervisor. Every episode runs on the same scene for three arms — the policy alone at 1.0x and at
// 1.8x the step limit, and Spotter at 1.8x — and the paper's tables are printed.
//
//   spotter_tabletop_eval [--episodes-per-task N] [--seed S] [--lanes L] [--out DIR] [--only TASK[:SEED:EPISODE]]
//                         [--latency paper-qwen] [--show-repairs]
//
// --latency paper-qwen adds the assumed service times of the paper's Qwen deployment (policy server, screener,
// judge) on the virtual clock, so that the time table means what the paper's does.
//
// --show-repairs prints every repair segment's execution log and the judge's review to stderr.
#include <spotter/backends/heuristic/tabletop_supervisor.hpp>
#include <spotter/backends/latency/latency.hpp>
#include <spotter/backends/policy/scripted_tabletop_policy.hpp>
#include <spotter/backends/sim/tabletop_env.hpp>
#include <spotter/backends/vlm/image_encoding.hpp>
#include <spotter/codec/montage.hpp>
#include <spotter/codec/trace_jsonl.hpp>
#include <spotter/primitives/executor.hpp>
#include <spotter/spotter.hpp>

#include <atomic>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <random>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

namespace {
using namespace spotter;
using Clock = VirtualClock;

enum class Arm { alone_1x, alone_18x, spotter_18x };
constexpr const char* arm_names[] = {"policy alone 1.0x", "policy alone 1.8x", "Spotter 1.8x"};

struct EpisodeId {
  const sim::TaskSpec* task;
  std::uint64_t seed;
  std::uint64_t episode;
};

struct Outcome {
  bool success = false;
  EpisodeResult result;
};

// Saves the montage of the windows the judge saw, for a few episodes.
struct MontageSaver {
  std::filesystem::path dir;
  std::string prefix;
  std::string episode;  // TASK:SEED:EPISODE
  int saved = 0;
  void save(const Window& w) {
    if (prefix.empty() || saved >= 3) return;
    const Montage m = build_montage(w.chunks, MontageLayout{});
    auto png = vlm::encode(m.image, vlm::ImageFormat::png);
    if (!png) return;
    std::ofstream(dir / fmt::format("{}_judge{}.png", prefix, ++saved), std::ios::binary)
        .write(reinterpret_cast<const char*>(png->data()), static_cast<std::streamsize>(png->size()));
  }
};

template <class J>
struct RecordingJudge {  // passes through, saving what the judge saw
  J& inner;
  MontageSaver& saver;
  task<result<Decision>> decide(const JudgeInput& in) {
    saver.save(in.window);
    co_return co_await inner.decide(in);
  }
  task<result<Review>> review(const ReviewInput& in) {
    auto r = co_await inner.review(in);
    if (show_repairs && in.report != nullptr) {
      std::string text =
          fmt::format("[{}] segment {}: {}\n", saver.episode, in.segment_index + 1, to_string(in.report->stop));
      for (const auto& line : in.report->log) text += "    " + line + "\n";
      if (r) text += fmt::format("  -> {}\n", r->note);
      std::fputs(text.c_str(), stderr);
    }
    co_return r;
  }
  bool show_repairs = false;
};

Outcome run_arm(const EpisodeId& id, Arm arm, asio::thread_pool& pool, Trace& trace, MontageSaver& saver,
                const latency::Profile& profile, bool show_repairs) {
  const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
  sim::WorldOptions world_options;
  world_options.render = arm == Arm::spotter_18x;
  auto world = sim::TabletopWorld::create(*id.task, env_seed, world_options);
  if (!world) {
    std::fprintf(stderr, "%s\n", world.error_value().describe().c_str());
    std::exit(1);
  }
  asio::io_context context;
  Clock clock(context);
  sim::EnvOptions env_options;
  env_options.record_frames = arm == Arm::spotter_18x;
  sim::TabletopEnv<Clock> env(**world, clock, pool, env_options);
  sim::ScriptedTabletopPolicy scripted(**world, env_seed + 7);
  heuristic::TelemetryScreener telemetry;
  heuristic::VisionJudge vision;
  RecordingJudge<heuristic::VisionJudge> recording{vision, saver, show_repairs};
  // Service times of a deployment on the virtual clock (all zero without --latency).
  latency::DelayedPolicy policy(scripted, clock, profile.inference, env_seed + 1);
  latency::DelayedScreener screener(telemetry, clock, profile.screener, env_seed + 2);
  latency::DelayedJudge judge(recording, clock, profile.judge, profile.review, env_seed + 3);
  const ExecutorLimits limits = sim::executor_limits(*id.task);
  PrimitiveExecutor<sim::TabletopEnv<Clock>> executor(env, limits);
  sim::TabletopOracle oracle(**world);
  const double factor = arm == Arm::alone_1x ? 1.0 : 1.8;
  const auto config = make_config({.task_id = id.task->id,
                                   .instruction = id.task->instruction,
                                   .step_budget = static_cast<std::int64_t>(id.task->official_steps * factor)});
  auto done = [&] { return oracle.task_succeeded(); };
  const Robot robot{.env = env, .policy = policy};
  auto result = run_to_completion(
      clock, arm == Arm::spotter_18x
                 ? run_episode(clock, robot, Supervision{screener, judge, executor}, done, config, trace)
                 : run_episode(clock, robot, done, config, trace));
  if (!result) {
    std::fprintf(stderr, "episode failed to run: %s\n", result.error_value().describe().c_str());
    std::exit(1);
  }
  return {oracle.task_succeeded(), std::move(*result)};
}

struct Row {
  EpisodeId id;
  Outcome arms[3];
};

double percent(int n, int d) { return d == 0 ? 0.0 : 100.0 * n / d; }

}  // namespace

int main(int argc, char** argv) {
  int per_task = 16;
  std::uint64_t seed = 500;
  int lanes = 2;
  bool show_repairs = false;
  latency::Profile profile{"none", {}, {}, {}, {}};
  std::string only;  // a task id, or TASK:SEED:EPISODE
  std::filesystem::path out = "tabletop_eval";
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    auto number = [&](long long lo, long long hi) -> long long {
      if (i + 1 >= argc) return lo - 1;
      const long long v = std::atoll(argv[++i]);
      return v < lo || v > hi ? lo - 1 : v;
    };
    if (arg == "--episodes-per-task") {
      per_task = static_cast<int>(number(1, 1000));
      if (per_task < 1) return std::fprintf(stderr, "--episodes-per-task: 1..1000\n"), 2;
    } else if (arg == "--seed") {
      const long long s = number(0, 1'000'000);
      if (s < 0) return std::fprintf(stderr, "--seed: 0..1000000\n"), 2;
      seed = static_cast<std::uint64_t>(s);
    } else if (arg == "--lanes") {
      lanes = static_cast<int>(number(1, 64));
      if (lanes < 1) return std::fprintf(stderr, "--lanes: 1..64\n"), 2;
    } else if (arg == "--only" && i + 1 < argc) {
      only = argv[++i];
    } else if (arg == "--latency" && i + 1 < argc) {
      if (std::string_view(argv[++i]) != "paper-qwen")
        return std::fprintf(stderr, "--latency: the known profile is paper-qwen\n"), 2;
      profile = latency::paper_qwen_profile();
    } else if (arg == "--show-repairs") {
      show_repairs = true;
    } else if (arg == "--out" && i + 1 < argc) {
      out = argv[++i];
    } else {
      std::fprintf(stderr,
                   "usage: %s [--episodes-per-task N] [--seed S] [--lanes L] [--out DIR] [--only TASK[:SEED:EPISODE]]\n"
                   "       [--latency paper-qwen] [--show-repairs]\n",
                   argv[0]);
      return 2;
    }
  }
  std::filesystem::create_directories(out);
  std::vector<Row> rows;
  for (const auto& task : sim::builtin_tasks())
    for (int e = 0; e < per_task; ++e) {
      if (!only.empty() && only != task.id && only != fmt::format("{}:{}:{}", task.id, seed, e)) continue;
      rows.push_back(Row{{&task, seed, static_cast<std::uint64_t>(e)}, {}});
    }
  if (rows.empty()) return std::fprintf(stderr, "--only %s matches no episode\n", only.c_str()), 2;
  std::printf("spotter %s tabletop evaluation: %zu episodes (%d per task, seed %llu), %d lanes, latency profile %s\n",
              version_string, rows.size(), per_task, static_cast<unsigned long long>(seed), lanes,
              profile.name.c_str());

  std::ofstream results(out / "results.jsonl"), traces(out / "traces.jsonl");
  std::mutex io;
  std::atomic<std::size_t> next{0}, finished{0};
  auto lane = [&] {
    asio::thread_pool pool(1);  // physics and rendering of this lane (one GL thread)
    for (std::size_t i = next++; i < rows.size(); i = next++) {
      Row& row = rows[i];
      const std::string name = fmt::format("{}:{}:{}", row.id.task->id, row.id.seed, row.id.episode);
      for (int a = 0; a < 3; ++a) {
        Trace trace;
        MontageSaver saver{out, a == 2 && row.id.episode == 0 ? row.id.task->id : std::string(), name};
        row.arms[a] = run_arm(row.id, static_cast<Arm>(a), pool, trace, saver, profile, show_repairs);
        std::lock_guard lock(io);
        const auto& r = row.arms[a].result;
        results
            << fmt::format(
                   R"({{"episode":"{}","arm":"{}","success":{},"end":"{}","steps":{},"wall_s":{:.3f},"sync_s":{:.3f},"judge_calls":{},"repairs":{},"tokens":{}}})",
                   name, arm_names[a], row.arms[a].success, to_string(r.end_reason), r.steps_used, r.summary.wall_s,
                   r.summary.sync_equivalent_s, r.summary.judge_calls, r.summary.repairs, r.summary.tokens.total())
            << '\n';
        if (a == 2) write_jsonl(traces, trace, name);
      }
      const std::size_t done = ++finished;
      if (done % 12 == 0 || done == rows.size()) {
        std::lock_guard lock(io);
        std::fprintf(stderr, "  %zu / %zu episodes\n", done, rows.size());
      }
    }
  };
  std::vector<std::thread> threads;
  for (int l = 0; l < lanes; ++l) threads.emplace_back(lane);
  for (auto& t : threads) t.join();

  // Success rates.
  auto rate = [&](int arm, int kind) {  // kind 0 pick-and-place, 1 mechanism, 2 all
    int n = 0, s = 0;
    for (const auto& r : rows) {
      const bool mech = r.id.task->kind != sim::TaskKind::pick_place;
      if (kind == 2 || (kind == 1) == mech) {
        ++n;
        s += r.arms[arm].success ? 1 : 0;
      }
    }
    return percent(s, n);
  };
  std::printf("\nSuccess (%%)                  pick-and-place   mechanism        all\n");
  for (int a = 0; a < 3; ++a) {
    std::printf("%-28s", arm_names[a]);
    for (int k = 0; k < 3; ++k) {
      const double v = rate(a, k);
      if (a == 2)
        std::printf(" %6.1f (%+5.1f)", v, v - rate(1, k));
      else
        std::printf(" %14.1f", v);
    }
    std::printf("\n");
  }
  // Paired difference Spotter - alone 1.8x, with a 95% bootstrap interval over episodes.
  std::vector<int> diff;
  int rescued = 0, lost = 0;
  for (const auto& r : rows) {
    const int d = static_cast<int>(r.arms[2].success) - static_cast<int>(r.arms[1].success);
    diff.push_back(d);
    rescued += d > 0 && r.arms[2].result.interventions > 0 ? 1 : 0;
    lost += d < 0 && r.arms[2].result.interventions > 0 ? 1 : 0;
  }
  std::mt19937 rng(12345);
  std::vector<double> means;
  std::uniform_int_distribution<std::size_t> pick(0, diff.size() - 1);
  for (int b = 0; b < 1000; ++b) {
    double sum = 0;
    for (std::size_t i = 0; i < diff.size(); ++i) sum += diff[pick(rng)];
    means.push_back(100.0 * sum / static_cast<double>(diff.size()));
  }
  std::sort(means.begin(), means.end());
  double mean = 0;
  for (int d : diff) mean += d;
  mean = 100.0 * mean / static_cast<double>(diff.size());
  std::printf("\nSpotter - policy alone 1.8x: %+.1f points, 95%% bootstrap interval [%+.1f, %+.1f] (1,000 resamples)\n",
              mean, means[25], means[974]);
  std::printf("episodes rescued by a repair: %d; lost after a repair: %d\n", rescued, lost);

  // Time per episode (robot time; virtual clock).
  std::printf(
      "\nTime per episode (s)          all    successful   failed   | sync-equivalent: all  successful  failed\n");
  for (int a = 0; a < 3; ++a) {
    double t[3] = {0, 0, 0}, s[3] = {0, 0, 0};
    int n[3] = {0, 0, 0};
    for (const auto& r : rows) {
      const auto& o = r.arms[a];
      for (int k : {0, o.success ? 1 : 2}) {
        t[k] += o.result.summary.wall_s;
        s[k] += o.result.summary.sync_equivalent_s;
        ++n[k];
      }
    }
    auto avg = [](double v, int c) { return c ? v / c : 0.0; };
    std::printf("%-28s %6.1f %10.1f %9.1f   | %20.1f %11.1f %7.1f\n", arm_names[a], avg(t[0], n[0]), avg(t[1], n[1]),
                avg(t[2], n[2]), avg(s[0], n[0]), avg(s[1], n[1]), avg(s[2], n[2]));
  }
  double calls = 0, repairs = 0;
  for (const auto& r : rows) {
    calls += r.arms[2].result.summary.judge_calls;
    repairs += r.arms[2].result.summary.repairs;
  }
  std::printf("\nSpotter: %.2f judge calls and %.2f repairs per episode\n", calls / static_cast<double>(rows.size()),
              repairs / static_cast<double>(rows.size()));
  std::printf("results: %s, traces: %s, montages: %s/*_judge*.png\n", (out / "results.jsonl").c_str(),
              (out / "traces.jsonl").c_str(), out.c_str());
  return 0;
}
