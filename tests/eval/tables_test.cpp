// The tables' statistics and figures, each recomputed by hand from a small results directory written here.
#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "spotter/codec/json.hpp"
#include "spotter/codec/trace_jsonl.hpp"
#include "spotter/eval/eval_info.hpp"
#include "spotter/eval/report.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/tables.hpp"
#include "spotter/eval/trace_file.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::eval;
using namespace std::chrono_literals;

TEST_CASE("tables: Wilson intervals, McNemar's exact test, the bootstrap and ROC-AUC against hand-computed values",
          "[tables]") {
  // Wilson, z = 1.96: p = 0.7 of 10 is [0.3968, 0.8922]; 0 of 2 is [0, 0.6576]; no episodes is [0, 1].
  CHECK(wilson_interval(7, 10).low == Approx(0.396778).epsilon(1e-5));
  CHECK(wilson_interval(7, 10).high == Approx(0.892209).epsilon(1e-5));
  CHECK(wilson_interval(0, 2).low == 0);
  CHECK(wilson_interval(0, 2).high == Approx(0.657620).epsilon(1e-5));
  CHECK(wilson_interval(0, 0).low == 0);
  CHECK(wilson_interval(0, 0).high == 1);
  // McNemar: 1 against 6 discordant pairs is 2 * (1 + 7) / 128; even splits are 1; 2,200 pairs do not underflow
  // into NaN.
  CHECK(mcnemar_exact_p(1, 6) == Approx(0.125));
  CHECK(mcnemar_exact_p(6, 1) == Approx(0.125));
  CHECK(mcnemar_exact_p(0, 0) == 1);
  CHECK(mcnemar_exact_p(5, 5) == 1);
  CHECK(mcnemar_exact_p(0, 5) == Approx(0.0625));
  CHECK(mcnemar_exact_p(1100, 1100) == Approx(1.0));
  CHECK(std::isfinite(mcnemar_exact_p(0, 2200)));
  // The bootstrap of a constant is that constant; of 0/1 values its interval lies inside [0, 1] around the mean.
  const Bootstrap constant = bootstrap_mean({2.5, 2.5, 2.5}, 7);
  CHECK(constant.mean == 2.5);
  CHECK(constant.interval.low == 2.5);
  CHECK(constant.interval.high == 2.5);
  CHECK(constant.resamples == 1000);
  const Bootstrap coin = bootstrap_mean({0, 1, 0, 1, 1, 0, 1, 1}, 7);
  CHECK(coin.mean == 0.625);
  CHECK(coin.interval.low < coin.mean);
  CHECK(coin.interval.high > coin.mean);
  CHECK(coin.interval.low >= 0);
  CHECK(coin.interval.high <= 1);
  CHECK(bootstrap_mean({0, 1, 0, 1, 1, 0, 1, 1}, 7).interval.low == coin.interval.low);  // seeded
  // AUC: positives {3, 5, 5} over negatives {1, 5}: 1 + 0 + 1 + 1/2 + 1 + 1/2 of 6 pairs.
  CHECK(*roc_auc({3, 5, 5}, {1, 5}) == Approx(4.0 / 6));
  CHECK(*roc_auc({9}, {1, 2}) == 1);
  CHECK(*roc_auc({1}, {1}) == 0.5);
  CHECK_FALSE(roc_auc({}, {1}).has_value());
  const auto curve = roc_curve({3, 5, 5}, {1, 5});
  REQUIRE(curve.size() == 4);  // start, 5, 3, 1
  CHECK(curve[1].threshold == 5);
  CHECK(curve[1].tpr == Approx(2.0 / 3));
  CHECK(curve[1].fpr == 0.5);
  CHECK(curve[2].tpr == 1);
  CHECK(curve[2].fpr == 0.5);
  CHECK(curve[3].fpr == 1);
}

TEST_CASE("tables: failure kinds from the judge's words", "[tables]") {
  CHECK(failure_kind("missed grasp: the fingers closed on nothing; the lime region is at pixel (3, 4)") == "no grasp");
  CHECK(failure_kind("premature release: the gripper let go of it in the air, short of the place") == "slip");
  CHECK(failure_kind("wrong object: the hand took something red, not the lime object") == "wrong object");
  CHECK(failure_kind("stopped short: the hand let go of the handle 4 cm into the pull") == "stopped short");
  CHECK(failure_kind("the gripper missed the plate by 2 cm") == "other");  // a near miss is not a grasp
  CHECK(failure_kind("The drawer is only half-way closed") == "stopped short");
  CHECK(failure_kind("the arm collided with the cabinet") == "other");
}

namespace {

/// A supervised episode's trace: `chunks` policy chunks of 16 steps, 0.8 s each; a screening of chunks (2k-1, 2k)
/// after each second chunk with `risks[k-1]`, a flag where it is at least 5; an intervention with `diagnosis` and a
/// 24-step repair after the window `repair_after` (0: none).
struct Episode {
  std::vector<int> risks;
  int repair_after = 0;  // the window (1-based) whose flag the judge confirmed
  std::string diagnosis;
};

std::pair<Trace, ResultLine> supervised_episode(const Episode& e, const std::string& task, std::uint64_t episode,
                                                bool success) {
  Trace t;
  duration now{};
  int chunk = 0, screened = 0, judged = 0;
  const int chunks = static_cast<int>(2 * e.risks.size());
  std::int64_t steps = 0;
  while (chunk < chunks) {
    ++chunk;
    const auto x = t.begin(EventKind::execution, now, chunk, chunk);
    t[x].steps = 16;
    steps += 16;
    now += 800ms;
    t.end(x, now);
    if (chunk % 2 != 0) continue;
    const int window = chunk / 2;
    const auto s = t.begin(EventKind::screening, now, chunk - 1, chunk);
    t[s].risk = e.risks[window - 1];
    t.end(s, now);
    ++screened;
    if (e.risks[window - 1] >= 5) t.instant(EventKind::flag, now, "risk", chunk - 1, chunk);
    if (window == e.repair_after) {
      const auto j = t.begin(EventKind::judge_call, now, chunk - 1, chunk);
      t[j].attempt = 1;
      t.end(j, now);
      ++judged;
      t.instant(EventKind::verdict, now, "intervene: " + e.diagnosis, chunk - 1, chunk);
      const auto r = t.begin(EventKind::repair_segment, now);
      t[r].steps = 24;
      t[r].in_repair = true;
      steps += 24;
      now += 1200ms;
      t.end(r, now);
    }
  }
  t.instant(EventKind::episode_end, now, "budget_spent");
  ResultLine l;
  l.task = task;
  l.seed = 500;
  l.episode = episode;
  l.arm = Arm::spotter;
  l.success = success;
  l.steps = steps;
  l.wall_s = to_seconds(now);
  l.interventions = e.repair_after > 0 ? 1 : 0;
  l.judge_calls = judged;
  l.screened_windows = screened;
  l.config = "c0ffee";
  return {std::move(t), std::move(l)};
}

ResultLine alone(const std::string& task, std::uint64_t episode, bool success, std::int64_t steps) {
  ResultLine l;
  l.task = task;
  l.seed = 500;
  l.episode = episode;
  l.arm = Arm::alone;
  l.success = success;
  l.steps = steps;
  l.wall_s = steps * 0.05;
  l.config = "c0ffee";
  return l;
}

}  // namespace

/// Five episodes of the policy alone and Spotter, with Spotter's traces (E5's is missing), in `dir`.
static void write_five_episodes(const std::string& dir) {
  std::filesystem::create_directories(dir + "/traces");
  std::ofstream results(dir + "/results.jsonl");
  const auto write = [&](std::pair<Trace, ResultLine> episode, const std::string& trace_name) {
    episode.second.trace = "traces/" + trace_name;
    std::ofstream trace(dir + "/" + episode.second.trace);
    write_jsonl(trace, episode.first);
    results << to_json(episode.second) << '\n';
  };
  // E1: alone fails; the screener flags window 2 (step 64 of the alone episode's 100), one repair fixes it; its
  // window 3 is screened after the repair.
  results << to_json(alone("PickLimeToPlate", 1, false, 100)) << '\n';
  write(supervised_episode({{2, 8, 9}, 2, "missed grasp: the fingers closed on nothing"}, "PickLimeToPlate", 1, true),
        "e1.jsonl");
  // E2: alone fails; nothing flagged (max risk 2).
  results << to_json(alone("PickLimeToPlate", 2, false, 96)) << '\n';
  write(supervised_episode({{1, 2, 0}, 0, ""}, "PickLimeToPlate", 2, false), "e2.jsonl");
  // E3: alone succeeds; nothing flagged (max risk 1).
  results << to_json(alone("OpenDrawer", 3, true, 64)) << '\n';
  write(supervised_episode({{0, 1}, 0, ""}, "OpenDrawer", 3, true), "e3.jsonl");
  // E4: alone succeeds; a false alarm in window 1 that the judge confirms, and the repair loses the episode.
  results << to_json(alone("OpenDrawer", 4, true, 64)) << '\n';
  write(
      supervised_episode({{6, 0}, 1, "premature release: the gripper let go of it in the air"}, "OpenDrawer", 4, false),
      "e4.jsonl");
  // E5: both succeed; its trace is missing (a problem, left out of the detector).
  results << to_json(alone("OpenDrawer", 5, true, 64)) << '\n';
  ResultLine e5 = supervised_episode({{0, 0}, 0, ""}, "OpenDrawer", 5, true).second;
  e5.trace = "traces/missing.jsonl";
  results << to_json(e5) << '\n';
  results.close();
}

TEST_CASE("tables: every figure of a five-episode run, recomputed by hand", "[tables]") {
  const std::string dir = test::fresh_temp_dir("tables", "five");
  write_five_episodes(dir);
  auto lines = merge_located({dir + "/results.jsonl"});
  REQUIRE(lines);
  REQUIRE(lines->size() == 10);
  const Tables t = make_tables(*lines, task_family, task_families());
  REQUIRE(t.reference == Arm::alone);
  REQUIRE(t.arms.size() == 2);
  const ArmTables& a = t.arms[0];
  const ArmTables& s = t.arms[1];
  CHECK(a.arm == Arm::alone);
  CHECK(s.arm == Arm::spotter);
  // Table 1, with Wilson intervals: 3 of 5 each; pick-and-place 0 of 2 and 1 of 2, mechanism 3 of 3 and 2 of 3.
  CHECK(a.success.successes == 3);
  CHECK(s.success.successes == 3);
  CHECK(s.success.wilson.low == Approx(0.230724).epsilon(1e-5));
  CHECK(s.success.wilson.high == Approx(0.882379).epsilon(1e-5));
  REQUIRE(s.by_family.size() == 2);
  CHECK(s.by_family[0].first == "pick-and-place");
  CHECK(s.by_family[0].second.successes == 1);
  CHECK(s.by_family[0].second.n == 2);
  CHECK(a.by_family[1].second.successes == 3);
  CHECK(s.by_family[1].second.successes == 2);
  // Paired: +1 (E1), 0, 0, -1 (E4), 0; McNemar on 1 against 1 is 1; E1 rescued by a repair, E4 lost after one.
  REQUIRE(s.paired.has_value());
  CHECK_FALSE(a.paired.has_value());
  CHECK(s.paired->episodes == 5);
  CHECK(s.paired->points == 0);
  CHECK(s.paired->won == 1);
  CHECK(s.paired->lost == 1);
  CHECK(s.paired->mcnemar_p == 1);
  CHECK(s.paired->rescued == 1);
  CHECK(s.paired->lost_after_repair == 1);
  CHECK(s.paired->bootstrap.low <= 0);
  CHECK(s.paired->bootstrap.high >= 0);
  // Table 5: judge calls per successful episode (E1 1, E3 0, E5 0) and per failed one (E2 0, E4 1).
  CHECK(s.judge_calls.successful == Approx(1.0 / 3));
  CHECK(s.judge_calls.failed == Approx(0.5));
  CHECK(s.repairs.all == Approx(0.4));
  // Detection and correction: I = {E1, E4}, E = {E1}, C = {E1}.
  CHECK(s.intervened == 2);
  CHECK(s.intervened_alone_failed == 1);
  CHECK(s.corrected_by_one == 1);
  REQUIRE(s.detection.has_value());
  CHECK(s.detection->percent() == 50);
  REQUIRE(s.correction.has_value());
  CHECK(s.correction->percent() == 100);
  // The detector, on E1-E4 (E5's trace is missing): positives (alone failed) E1 max risk 8, E2 max 2; negatives E3
  // max 1, E4 max 6. AUC = (8>1, 8>6, 2>1, 2<6) = 3/4. Flags: E1 (caught), E4 (false alarm).
  REQUIRE(t.detectors.size() == 1);
  const DetectorFigures& d = t.detectors[0];
  CHECK(d.arm == Arm::spotter);
  CHECK(d.episodes == 4);
  CHECK(d.failures == 2);
  REQUIRE(d.auc.has_value());
  CHECK(*d.auc == Approx(0.75));
  CHECK(d.tpr.successes == 1);
  CHECK(d.tpr.n == 2);
  CHECK(d.tnr.successes == 1);
  CHECK(d.tnr.n == 2);
  REQUIRE(d.balanced_accuracy.has_value());
  CHECK(*d.balanced_accuracy == Approx(0.5));
  // E1's first flag after 64 of the alone episode's 100 steps; E2 undetected counts 1.
  CHECK(d.detection_time == Approx((0.64 + 1.0) / 2));
  // E1's screening of window 3 (risk 9) came after its repair: not on the shared rollout, so 8 is the top threshold.
  REQUIRE(d.roc.size() == 5);  // the start, then 8, 6, 2 and 1 (which is (1, 1))
  CHECK(d.roc[1].threshold == 8);
  CHECK(d.roc[1].tpr == 0.5);
  CHECK(d.roc[1].fpr == 0);
  CHECK(d.roc.back().fpr == 1);
  // Taxonomy: E1 no grasp (PickLimeToPlate), E4 slip (OpenDrawer).
  REQUIRE(t.taxonomy.size() == 2);
  CHECK(t.taxonomy[0].task == "OpenDrawer");
  CHECK(t.taxonomy[0].counts.at("slip") == 1);
  CHECK(t.taxonomy[1].counts.at("no grasp") == 1);
  // The missing trace is a problem, named.
  REQUIRE(t.trace_problems.size() == 1);
  CHECK(t.trace_problems[0].episode == "OpenDrawer:500:5 spotter");
  CHECK_THAT(t.trace_problems[0].what, Catch::Contains("missing.jsonl: cannot read the trace"));
  CHECK(t.traces_read == 4);

  const std::string text = render_text(t);
  CHECK_THAT(text, Catch::Contains("60.0 [23.1, 88.2]"));
  CHECK_THAT(text, Catch::Contains("ROC-AUC"));
  CHECK_THAT(text, Catch::Contains("0.750"));
  CHECK_THAT(text, Catch::Contains("1 trace problem(s)"));
  const std::string md = render_markdown(t);
  CHECK_THAT(md, Catch::Contains("| spotter |"));
  CHECK_THAT(md, Catch::Contains("|---|"));
  const std::string json = to_json(t);
  CHECK_THAT(json, Catch::Contains(R"("auc":0.750000)"));
  CHECK_THAT(json, Catch::Contains(R"("mcnemar_p":1)"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("tables: a trace that disagrees with its line is shown and left out", "[tables]") {
  const std::string dir = test::fresh_temp_dir("tables", "disagree");
  std::filesystem::create_directories(dir + "/traces");
  auto [trace, line] = supervised_episode({{7, 0}, 0, ""}, "PickLimeToPlate", 1, false);
  line.trace = "traces/e.jsonl";
  line.screened_windows = 3;  // the trace has 2
  line.wall_s += 1.0;
  {
    std::ofstream t(dir + "/" + line.trace);
    write_jsonl(t, trace);
    std::ofstream r(dir + "/results.jsonl");
    r << to_json(alone("PickLimeToPlate", 1, false, 64)) << '\n' << to_json(line) << '\n';
  }
  auto lines = merge_located({dir + "/results.jsonl"});
  REQUIRE(lines);
  const Tables t = make_tables(*lines, task_family, task_families());
  REQUIRE(t.trace_problems.size() == 2);
  CHECK_THAT(t.trace_problems[0].what, Catch::Contains("2 screenings in the trace, 3 in the line"));
  CHECK_THAT(t.trace_problems[1].what, Catch::Contains("the trace ends at 3.200 s, the line says 4.200 s"));
  CHECK(t.detectors.empty());
  // A malformed line names the file and the line.
  {
    std::ofstream t2(dir + "/" + line.trace, std::ios::app);
    t2 << "{\"kind\":\"teleport\"}\n";
  }
  auto bad = read_trace(dir + "/" + line.trace);
  REQUIRE_FALSE(bad.has_value());
  CHECK_THAT(bad.error().message, Catch::Contains("e.jsonl:9: unknown kind \"teleport\""));
  std::filesystem::remove_all(dir);
}

TEST_CASE("eval_info.json: LeRobot's layout for the primary arm, every arm under spotter", "[tables][eval_info]") {
  std::vector<ResultLine> lines{alone("PickLimeToPlate", 1, false, 100), alone("OpenDrawer", 3, true, 64),
                                alone("PickLimeToPlate", 2, true, 96)};
  for (auto l : std::vector<ResultLine>(lines)) {
    l.arm = Arm::spotter;
    l.success = true;
    lines.push_back(l);
  }
  ResultLine infra = alone("OpenDrawer", 9, false, 3);
  infra.infra_failure = true;  // left out
  lines.push_back(infra);
  auto parsed = json::parse(lerobot_eval_info(lines, task_family));
  REQUIRE(parsed);
  const json::Value& v = *parsed;
  // The top level is Spotter's arm: 3 of 3.
  REQUIRE(v.find("overall") != nullptr);
  CHECK(v.find("overall")->find("pc_success")->number() == 100);
  CHECK(*v.find("overall")->find("n_episodes")->int64() == 3);
  CHECK(v.find("overall")->find("video_paths")->array().empty());
  const auto& per_task = v.find("per_task")->array();
  REQUIRE(per_task.size() == 2);  // OpenDrawer (mechanism), PickLimeToPlate (pick-and-place)
  CHECK(per_task[0].find("task_group")->string() == "mechanism");
  CHECK(*per_task[0].find("task_id")->int64() == 0);
  CHECK(per_task[1].find("task_group")->string() == "pick-and-place");
  CHECK(per_task[1].find("metrics")->find("successes")->array().size() == 2);
  CHECK(v.find("per_group")->find("pick-and-place")->find("pc_success")->number() == 100);
  const auto& episodes = v.find("per_episode")->array();
  REQUIRE(episodes.size() == 3);
  CHECK(*episodes[0].find("episode_ix")->int64() == 0);
  CHECK(*episodes[0].find("seed")->int64() == 256 * (500 + 3));  // the environment's seed
  CHECK(episodes[0].find("spotter")->find("episode")->string() == "OpenDrawer:500:3");
  // Every arm in the same layout: the policy alone 2 of 3, its infrastructure failure left out.
  const json::Value* spotter = v.find("spotter");
  REQUIRE(spotter != nullptr);
  CHECK(spotter->find("primary_arm")->string() == "spotter");
  const json::Value* a = spotter->find("arms")->find("alone");
  REQUIRE(a != nullptr);
  CHECK(*a->find("overall")->find("n_episodes")->int64() == 3);
  CHECK(a->find("overall")->find("pc_success")->number() == Approx(200.0 / 3));
  CHECK(a->find("per_group")->find("pick-and-place")->find("avg_max_reward")->number() == Approx(0.5));
}

TEST_CASE("report: every line listed, timelines with one element per event, problems named, hostile text escaped",
          "[tables][report]") {
  const std::string dir = test::fresh_temp_dir("tables", "report");
  write_five_episodes(dir);
  auto report = make_report({dir + "/results.jsonl"});
  REQUIRE(report);
  CHECK(report->episodes == 10);
  CHECK(report->timelines == 4);  // Spotter's E1-E4; the policy alone's lines name no trace
  REQUIRE(report->problems.size() == 1);
  CHECK_THAT(report->problems[0], Catch::Contains("OpenDrawer:500:5 spotter"));
  for (const char* episode :
       {"PickLimeToPlate:500:1", "PickLimeToPlate:500:2", "OpenDrawer:500:3", "OpenDrawer:500:4", "OpenDrawer:500:5"})
    CHECK_THAT(report->html, Catch::Contains(fmt::format("data-episode=\"{}\" data-task", episode)));
  CHECK_THAT(report->html, Catch::Contains("cannot read the trace"));
  // Self-contained: no link, source or URL but the SVG namespace's.
  CHECK(report->html.find("<link") == std::string::npos);
  CHECK(report->html.find(" src=") == std::string::npos);
  for (const char* scheme : {"http://", "https://", "//fonts", "url("})
    for (auto at = report->html.find(scheme); at != std::string::npos; at = report->html.find(scheme, at + 1))
      CHECK(report->html.compare(at, 26, "http://www.w3.org/2000/svg") == 0);

  // The timeline of E1: one element per event, by kind.
  auto events = read_trace(dir + "/traces/e1.jsonl");
  REQUIRE(events);
  std::map<std::string, int> in_trace;
  for (const auto& e : *events) ++in_trace[std::string(to_string(e.kind))];
  const std::string svg = timeline_svg(*events);
  for (const auto& [kind, n] : in_trace) {
    CAPTURE(kind);
    std::size_t drawn = 0;
    for (auto at = svg.find("data-kind=\"" + kind + "\""); at != std::string::npos;
         at = svg.find("data-kind=\"" + kind + "\"", at + 1))
      ++drawn;
    CHECK(drawn == static_cast<std::size_t>(n));
  }
  CHECK_THAT(svg, Catch::Contains("k-screening flagged"));

  // A diagnosis that tries to close the page's script is text.
  std::vector<TraceEvent> hostile(1);
  hostile[0].kind = EventKind::verdict;
  hostile[0].detail = "intervene: </script><script>alert(1)</script> & \"quotes\"";
  const std::string escaped = timeline_svg(hostile);
  CHECK(escaped.find("<script") == std::string::npos);
  CHECK_THAT(escaped, Catch::Contains("&lt;/script&gt;&lt;script&gt;alert(1)"));
  CHECK_THAT(escaped, Catch::Contains("&amp; &quot;quotes&quot;"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("report: a malformed result line is refused, or with --lenient skipped and named", "[tables][report]") {
  const std::string dir = test::fresh_temp_dir("tables", "lenient");
  write_five_episodes(dir);
  {
    std::ofstream results(dir + "/results.jsonl", std::ios::app);
    results << "{\"task\": 7}\n";
  }
  auto refused = make_report({dir + "/results.jsonl"});
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("results.jsonl:11:"));
  ReportOptions lenient;
  lenient.lenient = true;
  auto report = make_report({dir + "/results.jsonl"}, lenient);
  REQUIRE(report);
  REQUIRE(report->skipped.size() == 1);
  CHECK_THAT(report->skipped[0], Catch::Contains("results.jsonl:11:"));
  CHECK(report->episodes == 10);
  CHECK_THAT(report->html, Catch::Contains("Malformed result lines, skipped"));
  std::filesystem::remove_all(dir);
}
