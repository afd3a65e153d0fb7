// The schedule benchmark, in virtual time: episode times for the policy alone, Spotter with bounded
// asynchronous supervision, Spotter with supervision blocking execution (sync), and a VLM-led schedule that
// consults the judge every round, on scripted successful and failed episodes; then sweeps over K and over
// the judge's latency. Every number comes from run_episode itself, with latency wrappers on test doubles.
//
//   spotter_schedule_bench [--episodes N] [--json FILE] [--profile paper-qwen|none]
//                          [--inference S] [--screener S] [--judge S] [--review S] [--jitter F]
//
// The service times (seconds per call) and their jitter (a fraction of the mean) override the profile's, so
// "what if my judge took 8 s" is `--judge 8`.
#include <fmt/format.h>

#include <charconv>
#include <cmath>

#include <sys/utsname.h>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/latency/latency.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/testing/doubles.hpp"

namespace {
using namespace spotter;
using Clock = VirtualClock;

struct Schedule {
  std::string name;
  bool supervise = true;
  int lead_limit = 4;  // K
  bool judge_every_window = false;
  bool overlap = false;  // inference overlapped with execution (OverlapOptions, observed as a chunk starts)
  SeamRule seam = SeamRule::blend;
  bool prefix = false;  // the policy conditions on the frozen prefix (real-time chunking)
  int blend_steps = OverlapOptions{}.blend_steps;
  bool speculative = false;  // the judge called on a first flag (SupervisionSchedule::speculative_judge)
  bool lane = false;         // a screening lane while the judge deliberates (screen_while_judging)
};

struct Figures {
  double wall_s = 0, sync_equivalent_s = 0, judge_calls = 0, repairs = 0;
  double seam_jump = 0, inside_change = 0, seam_jerk = 0, inside_jerk = 0, stale_steps = 0, discarded = 0;
  double speculative_calls = 0, speculative_used = 0, speculative_wasted_s = 0;
};

// A policy whose chunks follow one smooth reference motion with an offset drawn per call, as a sampled policy's
// chunks do: smooth inside a chunk, a step at every seam. Conditioned on a frozen prefix it continues from the
// prefix's offset and eases into its own over 8 rows (real-time chunking's soft mask, in a stand-in's form).
class TrajectoryPolicy {
 public:
  TrajectoryPolicy(std::uint32_t seed, bool conditions) : rng_(seed), conditions_(conditions) {}
  task<result<ActionChunk>> infer(const Observation& o, std::string_view) { co_return chunk_from(o.step, nullptr); }
  task<result<ActionChunk>> infer(const Observation& o, std::string_view, const ActionPrefix& prefix) {
    co_return chunk_from(o.step, &prefix);
  }
  bool conditions_on_prefix() const { return conditions_; }

 private:
  static constexpr int horizon = 32, executed = 16, ease_rows = 8;
  static double reference(std::int64_t step, int column) {
    return column == 6 ? -1.0 : 0.3 * std::sin(2 * M_PI * static_cast<double>(step) / 80.0 + column);
  }
  ActionChunk chunk_from(std::int64_t step, const ActionPrefix* prefix) {
    std::normal_distribution<double> offset(0, 0.15), noise(0, 0.005);
    Eigen::RowVectorXd own(7), from(7);
    for (int c = 0; c < 7; ++c) own[c] = c == 6 ? 0.0 : offset(rng_);
    const int d = prefix ? std::min(prefix->delay_steps(), horizon) : 0;
    if (d > 0)
      for (int c = 0; c < 7; ++c) from[c] = prefix->actions(d - 1, c) - reference(step + d - 1, c);
    ActionChunk chunk;
    chunk.actions.resize(horizon, 7);
    chunk.execute_steps = executed;
    for (int r = 0; r < horizon; ++r) {
      if (r < d) {
        chunk.actions.row(r) = prefix->actions.row(r);
        continue;
      }
      const double w = d > 0 ? std::min(1.0, static_cast<double>(r - d + 1) / (ease_rows + 1)) : 1.0;
      for (int c = 0; c < 7; ++c)
        chunk.actions(r, c) =
            reference(step + r, c) + (d > 0 ? (1 - w) * from[c] : 0) + w * own[c] + (c == 6 ? 0 : noise(rng_));
    }
    return chunk;
  }
  std::mt19937 rng_;
  bool conditions_;
};

constexpr int successful_chunks = 20;  // a successful episode: the task is done after 20 chunks
constexpr int official_limit_steps = 400;
constexpr std::int64_t budget_steps = official_limit_steps * 18 / 10;  // 1.8x, as in the paper
constexpr int miss_chunk = 6;  // a failed episode closes on nothing here (and never recovers, or one repair fixes it)

// successful: done after 20 chunks; failed: a miss that no repair fixes, to the budget; repaired: the same miss,
// fixed by the judge's first repair (its verification holds), done once 20 policy chunks have run.
enum class Outcome { successful, failed, repaired };

Figures run_one(const Schedule& s, const latency::Profile& profile, Outcome outcome, std::uint32_t seed) {
  const bool successful = outcome == Outcome::successful;
  bool repaired = false;
  asio::io_context context;
  Clock clock(context);
  testing::ScriptedEnvironment env(clock);  // a chunk lasts its steps at 20 Hz
  TrajectoryPolicy fast_policy(seed + 5, s.prefix);
  testing::ScriptedScreener fast_screener(clock);
  testing::ScriptedJudge fast_judge(clock);
  testing::ScriptedRepairExecutor repairer(clock);
  latency::DelayedPolicy policy(fast_policy, clock, profile.inference, seed);
  latency::DelayedScreener screener(fast_screener, clock, profile.screener, seed + 1);
  latency::DelayedJudge judge(fast_judge, clock, profile.judge, profile.review, seed + 2);

  auto rng = std::make_shared<std::mt19937>(seed);
  env.gripper_events = [successful](int call) {
    std::vector<GripperEvent> events;
    if (!successful && call == miss_chunk)
      events.push_back(GripperEvent{0, GripperEventKind::closed, 0.0, 0, Eigen::Vector3d::Zero()});
    return events;
  };
  // The screener: occasional false alarms; after the miss it flags half the windows.
  fast_screener.risk = [rng, successful, &repaired](const Window& w) {
    const double p = (!successful && !repaired && w.last_index() >= miss_chunk) ? 0.5 : 0.08;
    return std::bernoulli_distribution(p)(*rng) ? 6 : 1;
  };
  int decisions = 0;
  fast_judge.decide_fn = [&](const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      repaired = outcome == Outcome::repaired;
      d.expectation_check = repaired ? ExpectationOutcome::held : ExpectationOutcome::failed;
      return d;
    }
    if (successful || repaired || in.window.last_index() < miss_chunk) return d;  // nothing wrong: ok
    d.verdict = Verdict::intervene;
    d.expectation = "the gripper holds the object after the lift";
    const int kind = decisions++ % 3;  // a different kind of repair each time
    if (kind == 0)
      d.plan.steps = {Step{Retreat{RetreatTarget::pregrasp_anchor}}, Step{SetGripper{GripperCommand::open}},
                      Step{HandBack{}}};
    if (kind == 1) d.plan.steps = {Step{RotateWrist{0.3}}, Step{Lift{0.05}}, Step{HandBack{}}};
    if (kind == 2)
      d.plan.steps = {Step{MoveBy{Eigen::Vector3d(0.03, 0, 0)}}, Step{SetGripper{GripperCommand::close}},
                      Step{HandBack{}}};
    return d;
  };

  Trace trace;
  auto config = make_config({.task_id = "schedule", .instruction = "pick the object", .step_budget = budget_steps});
  config.lead_limit_chunks = s.lead_limit;
  if (s.judge_every_window) config.trigger = rules::TriggerMode::every_window;
  config.overlap.enabled = s.overlap;
  config.overlap.seam = s.seam;
  config.overlap.blend_steps = s.blend_steps;
  config.schedule.speculative_judge = s.speculative;
  config.schedule.screen_while_judging = s.lane;
  auto done = [&] { return (successful || repaired) && env.execute_calls() >= successful_chunks; };
  const Robot robot{env, policy};
  auto result = run_to_completion(
      clock, s.supervise ? run_episode(clock, robot, Supervision{screener, judge, repairer}, done, config, trace)
                         : run_episode(clock, robot, done, config, trace));
  if (!result) {
    std::fprintf(stderr, "%s: %s\n", s.name.c_str(), result.error().describe().c_str());
    std::exit(1);
  }
  const auto& sum = result->summary;
  const SeamStats& seams = result->seams;
  return {sum.wall_s,
          sum.sync_equivalent_s,
          static_cast<double>(sum.judge_calls),
          static_cast<double>(sum.repairs),
          seams.jump_mean,
          seams.inside_change_median,
          seams.jerk_mean,
          seams.inside_jerk_median,
          static_cast<double>(sum.stale_steps_total),
          static_cast<double>(sum.chunks_discarded),
          static_cast<double>(sum.speculative_calls),
          static_cast<double>(sum.speculative_used),
          sum.speculative_wasted_s};
}

struct Row {
  std::string name;
  Figures successful, failed, repaired;
};

Row measure(const Schedule& s, const latency::Profile& profile, int episodes) {
  Row row{s.name, {}, {}, {}};
  for (int kind = 0; kind < 3; ++kind) {
    Figures& f = kind == 0 ? row.successful : kind == 1 ? row.failed : row.repaired;
    for (int e = 0; e < episodes; ++e) {
      // (a repaired episode draws a failed one's seed: the same miss, the same screener draws up to it)
      const auto seed = static_cast<std::uint32_t>(1000 * std::min(kind, 1) + e);
      const Figures one = run_one(s, profile, static_cast<Outcome>(kind), seed);
      f.wall_s += one.wall_s / episodes;
      f.sync_equivalent_s += one.sync_equivalent_s / episodes;
      f.judge_calls += one.judge_calls / episodes;
      f.repairs += one.repairs / episodes;
      f.seam_jump += one.seam_jump / episodes;
      f.inside_change += one.inside_change / episodes;
      f.seam_jerk += one.seam_jerk / episodes;
      f.inside_jerk += one.inside_jerk / episodes;
      f.stale_steps += one.stale_steps / episodes;
      f.discarded += one.discarded / episodes;
      f.speculative_calls += one.speculative_calls / episodes;
      f.speculative_used += one.speculative_used / episodes;
      f.speculative_wasted_s += one.speculative_wasted_s / episodes;
    }
  }
  return row;
}

std::string json_row(const Row& r) {
  auto fig = [](const Figures& f) {
    return fmt::format(
        R"({{"wall_s":{:.3f},"sync_equivalent_s":{:.3f},"judge_calls":{:.3f},"repairs":{:.3f},"seam_jump":{:.4f},)"
        R"("inside_change":{:.4f},"seam_jerk":{:.4f},"inside_jerk":{:.4f},"stale_steps":{:.2f},"discarded":{:.2f},)"
        R"("speculative_calls":{:.3f},"speculative_used":{:.3f},"speculative_wasted_s":{:.3f}}})",
        f.wall_s, f.sync_equivalent_s, f.judge_calls, f.repairs, f.seam_jump, f.inside_change, f.seam_jerk,
        f.inside_jerk, f.stale_steps, f.discarded, f.speculative_calls, f.speculative_used, f.speculative_wasted_s);
  };
  return fmt::format(R"({{"schedule":"{}","successful":{},"failed":{},"repaired":{}}})", r.name, fig(r.successful),
                     fig(r.failed), fig(r.repaired));
}

// A whole number or a decimal, nothing after it ("2x" is an error, not 2).
std::optional<double> strict_number(std::string_view text) {
  double value = 0;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (error != std::errc{} || end != text.data() + text.size() || !std::isfinite(value)) return std::nullopt;
  return value;
}

int usage(const char* self, const std::string& why) {
  if (!why.empty()) std::fprintf(stderr, "%s: %s\n", self, why.c_str());
  std::fprintf(stderr,
               "usage: %s [--episodes N] [--json FILE] [--profile paper-qwen|none]\n"
               "          [--inference S] [--screener S] [--judge S] [--review S] [--jitter F]\n",
               self);
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  int episodes = 20;
  std::string json_path;
  latency::Profile profile = latency::paper_qwen_profile();
  std::optional<double> jitter;
  std::vector<std::pair<latency::Model*, double>> overrides;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--help" || arg == "-h") return usage(argv[0], ""), 0;
    if (i + 1 >= argc) return usage(argv[0], std::string(arg) + " needs a value");
    const std::string_view value = argv[++i];
    if (arg == "--episodes") {
      const auto n = strict_number(value);
      if (!n || *n < 1 || *n > 10'000 || *n != std::floor(*n))
        return usage(argv[0], "--episodes: a whole number 1..10000");
      episodes = static_cast<int>(*n);
    } else if (arg == "--json") {
      json_path = value;
    } else if (arg == "--profile") {
      auto named = latency::profile_named(value);
      if (!named) return usage(argv[0], "--profile: paper-qwen or none");
      profile = *named;
    } else if (arg == "--jitter") {
      jitter = strict_number(value);
      if (!jitter || *jitter < 0 || *jitter >= 1) return usage(argv[0], "--jitter: a fraction in [0, 1)");
    } else if (arg == "--inference" || arg == "--screener" || arg == "--judge" || arg == "--review") {
      const auto s = strict_number(value);
      if (!s || *s < 0 || *s > 3600) return usage(argv[0], std::string(arg) + ": seconds in [0, 3600]");
      latency::Model* model = arg == "--inference"  ? &profile.inference
                              : arg == "--screener" ? &profile.screener
                              : arg == "--judge"    ? &profile.judge
                                                    : &profile.review;
      overrides.emplace_back(model, *s);
    } else {
      return usage(argv[0], "unknown option " + std::string(arg));
    }
  }
  for (auto [model, s] : overrides) model->mean = from_seconds(s);
  if (!overrides.empty() || jitter) profile.name = "custom (" + profile.name + " with overrides)";
  if (jitter) {
    profile.inference.jitter = profile.screener.jitter = profile.judge.jitter = profile.review.jitter = *jitter;
  }
  utsname machine{};
  uname(&machine);
  std::printf("spotter schedule benchmark (virtual time) on %s %s %s\n", machine.sysname, machine.release,
              machine.machine);
  std::printf(
      "profile %s: inference %.1f s, screener %.1f s, judge %.1f s, review %.1f s (+-%.0f%%); Cosmos chunks "
      "(16 of 32 steps, 20 Hz), W = 2; %d successful (done after %d chunks) and %d failed (empty grasp at "
      "chunk %d, budget %lld steps) episodes per row\n\n",
      profile.name.c_str(), to_seconds(profile.inference.mean), to_seconds(profile.screener.mean),
      to_seconds(profile.judge.mean), to_seconds(profile.review.mean), 100 * profile.judge.jitter, episodes,
      successful_chunks, episodes, miss_chunk, static_cast<long long>(budget_steps));

  const std::vector<Schedule> schedules = {
      {"policy alone", false, 4, false},
      {"Spotter, async (K = 4)", true, 4, false},
      {"Spotter, sync (blocks on every check)", true, 2, false},
      {"VLM-led (judge every round, blocking)", true, 2, true},
      {"policy alone, overlapped (hold)", false, 4, false, true, SeamRule::hold},
      {"policy alone, overlapped (blend 4)", false, 4, false, true, SeamRule::blend, false, 4},
      {"policy alone, overlapped (blend 6)", false, 4, false, true, SeamRule::blend, false, 6},
      {"policy alone, overlapped (blend 8)", false, 4, false, true, SeamRule::blend, false, 8},
      {"policy alone, overlapped (RTC prefix)", false, 4, false, true, SeamRule::blend, true},
      {"Spotter, async, overlapped (blend)", true, 4, false, true, SeamRule::blend},
      {"Spotter, async, overlapped (RTC prefix)", true, 4, false, true, SeamRule::blend, true},
      {"Spotter, async, speculative judge", true, 4, false, false, SeamRule::blend, false, 6, true},
      {"Spotter, overlapped (RTC) + speculative", true, 4, false, true, SeamRule::blend, true, 6, true},
      {"Spotter, async, screening while judging", true, 4, false, false, SeamRule::blend, false, 6, false, true},
      {"Spotter, overlapped (RTC) + lane", true, 4, false, true, SeamRule::blend, true, 6, false, true},
      {"Spotter, all three (overlap, speculative, lane)", true, 4, false, true, SeamRule::blend, true, 6, true, true},
  };
  std::vector<Row> rows;
  for (const auto& s : schedules) rows.push_back(measure(s, profile, episodes));
  const Row& alone = rows.front();
  const Row& async = rows[1];
  std::printf("%-40s %12s %9s %12s %9s %12s %9s %8s %8s %8s\n", "schedule", "successful", "x alone", "failed",
              "x alone", "repaired", "x async", "judge/s", "judge/f", "judge/r");
  for (const auto& r : rows)
    std::printf("%-40s %10.1f s %8.2fx %10.1f s %8.2fx %10.1f s %8.2fx %8.2f %8.2f %8.2f\n", r.name.c_str(),
                r.successful.wall_s, r.successful.wall_s / alone.successful.wall_s, r.failed.wall_s,
                r.failed.wall_s / alone.failed.wall_s, r.repaired.wall_s, r.repaired.wall_s / async.repaired.wall_s,
                r.successful.judge_calls, r.failed.judge_calls, r.repaired.judge_calls);
  std::printf("\nspeculative judge calls per episode (failed / repaired): made, used, judge time cancelled\n");
  for (const auto& r : rows)
    if (r.failed.speculative_calls + r.repaired.speculative_calls > 0)
      std::printf("%-40s %6.2f %6.2f %7.1f s   %6.2f %6.2f %7.1f s\n", r.name.c_str(), r.failed.speculative_calls,
                  r.failed.speculative_used, r.failed.speculative_wasted_s, r.repaired.speculative_calls,
                  r.repaired.speculative_used, r.repaired.speculative_wasted_s);
  std::printf(
      "\nseams (successful episodes; |a| over the 6 motion columns, per step; the paper's schedule has seams "
      "too):\n%-40s %10s %10s %8s %10s %10s %8s %9s %9s\n",
      "schedule", "jump", "inside", "ratio", "jerk", "inside", "ratio", "stale/r", "discards");
  for (const auto& r : rows) {
    const Figures& f = r.successful;
    std::printf("%-40s %10.4f %10.4f %7.2fx %10.4f %10.4f %7.2fx %9.1f %9.2f\n", r.name.c_str(), f.seam_jump,
                f.inside_change, f.seam_jump / f.inside_change, f.seam_jerk, f.inside_jerk, f.seam_jerk / f.inside_jerk,
                r.repaired.stale_steps, f.discarded + r.failed.discarded);
  }
  std::printf(
      "\nasync run, sync-equivalent computed from its trace: successful %.1f s, failed %.1f s (measured sync "
      "run: %.1f s, %.1f s)\n",
      rows[1].successful.sync_equivalent_s, rows[1].failed.sync_equivalent_s, rows[2].successful.wall_s,
      rows[2].failed.wall_s);

  std::printf("\nsweep over the lead limit K (async; overlapped: RTC prefix):\n%-12s %12s %12s %14s %14s\n", "K",
              "successful", "failed", "overlapped/s", "overlapped/f");
  std::vector<Row> k_rows;
  for (int k : {1, 2, 3, 4, 6, 8}) {
    Row r = measure({fmt::format("K = {}", k), true, k, false}, profile, episodes);
    Row o =
        measure({fmt::format("K = {}, overlapped", k), true, k, false, true, SeamRule::blend, true}, profile, episodes);
    std::printf("%-12s %10.1f s %10.1f s %12.1f s %12.1f s\n", r.name.c_str(), r.successful.wall_s, r.failed.wall_s,
                o.successful.wall_s, o.failed.wall_s);
    k_rows.push_back(r);
    k_rows.push_back(o);
  }
  std::printf(
      "\nwhat if the judge took longer or shorter (K = 4; fast: overlapped (RTC) + speculative judge):\n"
      "%-8s %10s %10s %10s %10s %10s %10s %10s %10s\n",
      "judge", "async/s", "async/f", "async/r", "sync/s", "sync/f", "fast/s", "fast/f", "fast/r");
  std::vector<Row> judge_rows;
  for (int seconds_per_call : {5, 10, 20, 40}) {
    auto p = profile;
    p.judge.mean = std::chrono::seconds(seconds_per_call);
    Row a = measure({fmt::format("async judge {} s", seconds_per_call), true, 4, false}, p, episodes);
    Row s = measure({fmt::format("sync judge {} s", seconds_per_call), true, 2, false}, p, episodes);
    Row o = measure(
        {fmt::format("fast judge {} s", seconds_per_call), true, 4, false, true, SeamRule::blend, true, 6, true}, p,
        episodes);
    std::printf("%-8s %8.1f s %8.1f s %8.1f s %8.1f s %8.1f s %8.1f s %8.1f s %8.1f s\n",
                fmt::format("{} s", seconds_per_call).c_str(), a.successful.wall_s, a.failed.wall_s, a.repaired.wall_s,
                s.successful.wall_s, s.failed.wall_s, o.successful.wall_s, o.failed.wall_s, o.repaired.wall_s);
    judge_rows.push_back(a);
    judge_rows.push_back(s);
    judge_rows.push_back(o);
  }
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << "{\"profile\":\"" << profile.name << "\",\"episodes\":" << episodes << ",\"schedules\":[";
    for (std::size_t i = 0; i < rows.size(); ++i) out << (i ? "," : "") << json_row(rows[i]);
    out << "],\"k_sweep\":[";
    for (std::size_t i = 0; i < k_rows.size(); ++i) out << (i ? "," : "") << json_row(k_rows[i]);
    out << "],\"judge_sweep\":[";
    for (std::size_t i = 0; i < judge_rows.size(); ++i) out << (i ? "," : "") << json_row(judge_rows[i]);
    out << "]}\n";
    std::printf("\nJSON: %s\n", json_path.c_str());
  }
  return 0;
}
