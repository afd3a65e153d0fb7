// Randomized schedules: whatever the latencies, flags and verdicts, the trace shows the lead invariant
// i - j <= K, pauses only at the lead limit or for a confirmed error, and every policy chunk checked exactly once
// and screened exactly once — or listed in the result as unchecked when the episode ended first.
#include <algorithm>
#include <iostream>
#include <map>
#include <random>
#include <set>

#include "spotter/codec/trace_jsonl.hpp"
#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;

namespace {

struct Schedule {
  int lead_limit = 1;
  int period = 1;
  std::uint32_t seed = 0;
};

// Latency up to 10x a chunk (0.8 s), sometimes zero.
duration random_latency(std::mt19937& rng) {
  std::uniform_int_distribution<int> ms(0, 8000);
  return std::bernoulli_distribution(0.2)(rng) ? duration::zero() : std::chrono::milliseconds(ms(rng));
}

void check_schedule(const Schedule& s) {
  Rig rig;
  rig.config.lead_limit_chunks = s.lead_limit;
  rig.config.screening_period_chunks = s.period;
  rig.config.step_budget = 16 * 30;
  auto rng = std::make_shared<std::mt19937>(s.seed);
  const auto screener_scale = random_latency(*rng);
  const auto judge_scale = random_latency(*rng);
  const double flag_rate = std::uniform_real_distribution<double>(0.0, 0.8)(*rng);
  const double intervene_rate = std::uniform_real_distribution<double>(0.0, 1.0)(*rng);
  rig.config.trigger = static_cast<rules::TriggerMode>(std::uniform_int_distribution<int>(0, 2)(*rng));
  rig.screener.latency = [rng, screener_scale](int) {
    return duration(static_cast<duration::rep>(std::uniform_real_distribution<double>(0.5, 1.5)(*rng) *
                                               static_cast<double>(screener_scale.count())));
  };
  rig.screener.risk = [rng, flag_rate](const Window&) { return std::bernoulli_distribution(flag_rate)(*rng) ? 7 : 1; };
  rig.screener.fail_call = [rng](int) { return std::bernoulli_distribution(0.05)(*rng); };
  rig.judge.latency = [rng, judge_scale](int) {
    return duration(static_cast<duration::rep>(std::uniform_real_distribution<double>(0.5, 1.5)(*rng) *
                                               static_cast<double>(judge_scale.count())));
  };
  rig.judge.fail_call = [rng](int) { return std::bernoulli_distribution(0.05)(*rng); };
  rig.judge.decide_fn = [rng, intervene_rate](const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) d.expectation_check = ExpectationOutcome::held;
    if (std::bernoulli_distribution(intervene_rate)(*rng)) {
      d = spotter::test::intervene_with(testing::lift_and_hand_back(0.01 * in.window.first_index()));
      if (std::bernoulli_distribution(0.3)(*rng)) d.plan.steps.insert(d.plan.steps.begin(), Step{Act{1}});
    }
    return d;
  };
  rig.judge.review_fn = [rng](const ReviewInput&) {
    Review r;
    if (std::bernoulli_distribution(0.3)(*rng)) {
      r.verdict = ReviewVerdict::continue_repair;
      r.next = testing::lift_and_hand_back(0.02);
    }
    return r;
  };

  const auto result = rig.run();
  if (std::getenv("DUMP_TRACE")) write_jsonl(std::cerr, rig.trace);
  INFO("K=" << s.lead_limit << " W=" << s.period << " seed=" << s.seed);
  REQUIRE(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == rig.config.step_budget);

  int j = 0;                 // latest checked chunk, as the trace tells it
  int last_checked = 0;      // window_checked ranges must be disjoint and increasing
  int accepted_repairs = 0;  // intervene verdicts acted upon, so far
  int pauses = 0;
  duration cursor{};  // the policy loop's timeline
  bool ended = false;
  for (const TraceEvent& e : rig.trace.events()) {
    switch (e.kind) {
      case EventKind::window_checked:
        REQUIRE(e.chunk_first == last_checked + 1);
        REQUIRE(e.chunk_last >= e.chunk_first);
        last_checked = e.chunk_last;
        j = std::max(j, e.chunk_last);
        break;
      case EventKind::inference:
        if (!e.in_repair) {
          REQUIRE(e.chunk_first - j <= s.lead_limit);
          REQUIRE(e.lead == e.chunk_first - j);
        }
        break;
      case EventKind::lead_pause:
        REQUIRE(e.chunk_first - j == s.lead_limit + 1);  // only AT the lead limit
        break;
      case EventKind::repair_pause:
        ++pauses;
        REQUIRE(pauses <= accepted_repairs);  // only for a confirmed error
        break;
      case EventKind::repair_abandoned:
        --accepted_repairs;
        break;
      case EventKind::episode_end:
        ended = true;
        break;
      default:
        break;
    }
    const bool policy_loop_span = e.kind == EventKind::inference || e.kind == EventKind::execution ||
                                  e.kind == EventKind::lead_pause || e.kind == EventKind::repair_pause;
    if (policy_loop_span && !e.in_repair && !ended) {
      REQUIRE(e.start == cursor);  // no gap: busy, at the lead limit, or parked
      cursor = e.end;
    }
    if (e.kind == EventKind::verdict && e.detail.rfind("intervene", 0) == 0) ++accepted_repairs;
    if (e.kind == EventKind::repair_suppressed || e.kind == EventKind::plan_rejected) {
      if (!e.in_repair) --accepted_repairs;
    }
  }
  CHECK(pauses == result.interventions);
  // Closed: every span ended, nothing after episode_end (the supervisor's calls in flight were cancelled).
  REQUIRE(rig.trace.events().back().kind == EventKind::episode_end);
  REQUIRE(rig.trace.count(EventKind::episode_end) == 1);
  for (const TraceEvent& e : rig.trace.events()) REQUIRE(!e.open);
  CHECK(result.summary.max_lead <= s.lead_limit);

  // Exactly once: every policy chunk that ran is in one window_checked range, and (with a screener) in one
  // screened window, unless the result lists it as never checked.
  std::set<int> policy_chunks;
  std::map<int, int> checked, screened;
  for (const TraceEvent& e : rig.trace.events()) {
    if (e.kind == EventKind::execution && !e.in_repair) policy_chunks.insert(e.chunk_first);
    if (e.kind == EventKind::window_checked)
      for (int c = e.chunk_first; c <= e.chunk_last; ++c) ++checked[c];
  }
  for (const auto& w : rig.screener.windows)
    for (const auto& c : w.chunks)
      if (c->source == ChunkSource::policy) ++screened[c->index];
  const auto& unchecked = result.unchecked_chunks;
  REQUIRE(std::is_sorted(unchecked.begin(), unchecked.end()));
  const bool screener_mode = rig.config.trigger != rules::TriggerMode::every_window;
  for (int c : policy_chunks) {
    INFO("chunk " << c);
    const bool listed = std::count(unchecked.begin(), unchecked.end(), c) == 1;
    REQUIRE(screened[c] <= 1);
    // Listed and screened: its screening returned, but the judge call its check needed was cut by the end.
    if (screener_mode && !listed) REQUIRE(screened[c] == 1);
    REQUIRE(checked[c] <= 1);
    if (!listed) REQUIRE(checked[c] == 1);
  }
  for (int c : unchecked) REQUIRE(policy_chunks.count(c) == 1);
}

}  // namespace

TEST_CASE("randomized schedules keep the lead invariant and pause only when allowed", "[run_episode][property]") {
  int schedules = 0;
  for (int k = 1; k <= 6; ++k)
    for (int w = 1; w <= 3; ++w)
      for (std::uint32_t seed = 0; seed < 70; ++seed) {
        check_schedule(Schedule{k, w, seed * 7919u + static_cast<std::uint32_t>(k * 31 + w)});
        ++schedules;
      }
  CHECK(schedules >= 1000);
}
