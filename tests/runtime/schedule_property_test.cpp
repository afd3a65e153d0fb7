// Randomized schedules: whatever the latencies, flags and verdicts, the trace shows the lead invariant
// i - j <= K, pauses only at the lead limit or for a confirmed error, and every policy chunk checked exactly once
// and screened exactly once — or listed in the result as unchecked when the episode ended first. With inference
// overlapped too: executor spans never overlap, d is the prefix as executed, and no chunk runs from a reply taken
// later than overlap.max_wait_steps after its prefix.
#include <algorithm>
#include <iostream>
#include <map>
#include <random>
#include <set>

#include "spotter/codec/trace_jsonl.hpp"
#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;
using std::chrono::milliseconds;

namespace {

struct Schedule {
  int lead_limit = 1;
  int period = 1;
  std::uint32_t seed = 0;
  bool overlap = false;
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

  rig.config.schedule.speculative_judge = std::bernoulli_distribution(0.5)(*rng);
  rig.config.schedule.screen_while_judging = std::bernoulli_distribution(0.5)(*rng);
  OverlapOptions& overlap = rig.config.overlap;
  if (s.overlap) {
    overlap.enabled = true;
    overlap.observe_before_end_steps = std::uniform_int_distribution<int>(0, 20)(*rng);
    overlap.seam = std::bernoulli_distribution(0.5)(*rng) ? SeamRule::blend : SeamRule::hold;
    overlap.max_wait_steps = std::uniform_int_distribution<int>(0, 20)(*rng);
    overlap.max_discards = 1000;  // (the stale_chunks end has its own test)
    rig.policy.takes_prefix = std::bernoulli_distribution(0.5)(*rng);
    const int scale_ms = std::uniform_int_distribution<int>(0, 2000)(*rng);
    rig.policy.latency = [rng, scale_ms](int) {
      return milliseconds(std::uniform_int_distribution<int>(scale_ms / 2, scale_ms + scale_ms / 2)(*rng));
    };
  }

  const auto result = rig.run();
  if (std::getenv("DUMP_TRACE")) write_jsonl(std::cerr, rig.trace);
  INFO("K=" << s.lead_limit << " W=" << s.period << " seed=" << s.seed << " overlap=" << s.overlap << " speculative="
            << rig.config.schedule.speculative_judge << " lane=" << rig.config.schedule.screen_while_judging);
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
      case EventKind::execution:
        if (!e.in_repair) REQUIRE(e.chunk_first - j <= s.lead_limit);  // when the chunk started
        break;
      case EventKind::inference:
        if (!e.in_repair && !e.overlapped) {  // (an overlapped one is asked for before its chunk may start)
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
    const bool policy_loop_span = (e.kind == EventKind::inference && !e.overlapped) || e.kind == EventKind::execution ||
                                  e.kind == EventKind::lead_pause || e.kind == EventKind::repair_pause ||
                                  e.kind == EventKind::seam_wait;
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
  // Every speculative call's fate is decided exactly once (used, or cancelled and awaited).
  REQUIRE(static_cast<int>(rig.trace.count(EventKind::speculation)) == result.summary.speculative_calls);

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

  // One motion at a time: policy chunks and repair segments (an act step's chunk runs inside its segment) never
  // overlap in time.
  std::vector<std::pair<duration, duration>> motion;
  std::map<int, const TraceEvent*> executions;  // policy chunks by index
  for (const TraceEvent& e : rig.trace.events()) {
    if ((e.kind == EventKind::execution && !e.in_repair) || e.kind == EventKind::repair_segment)
      motion.emplace_back(e.start, e.end);
    if (e.kind == EventKind::execution && !e.in_repair) executions[e.chunk_first] = &e;
  }
  std::sort(motion.begin(), motion.end());
  for (std::size_t i = 1; i < motion.size(); ++i) REQUIRE(motion[i].first >= motion[i - 1].second);
  if (!s.overlap) return;

  // An overlapped reply that ran: d is the previous chunk's frozen tail as executed, it was taken no later than
  // max_wait_steps after that tail (20 Hz: 50 ms a step), and never before it arrived.
  std::set<int> discarded;
  for (const TraceEvent& e : rig.trace.events())
    if (e.kind == EventKind::chunk_discarded) discarded.insert(e.chunk_first);
  for (const TraceEvent& e : rig.trace.events()) {
    if (e.kind != EventKind::inference || !e.overlapped || e.cancelled) continue;
    const int c = e.chunk_first;
    INFO("overlapped reply for chunk " << c);
    REQUIRE(executions.count(c - 1) == 1);
    const TraceEvent& before = *executions.at(c - 1);
    const int s_steps = overlap.observe_before_end_steps;
    const std::int64_t frozen = s_steps == 0 || s_steps > before.steps ? before.steps : s_steps;
    REQUIRE(e.steps == frozen);
    if (discarded.count(c) || executions.count(c) == 0) continue;
    const TraceEvent& ran = *executions.at(c);
    REQUIRE(ran.start >= e.end);
    REQUIRE(ran.start - before.end <= milliseconds(50) * overlap.max_wait_steps);
  }
  // A policy that conditions on the prefix was told each call's prefix, as long as the robot then executed.
  if (rig.policy.takes_prefix) {
    std::vector<int> told;
    for (const TraceEvent& e : rig.trace.events())
      if (e.kind == EventKind::inference && e.overlapped) told.push_back(e.cancelled ? -1 : static_cast<int>(e.steps));
    REQUIRE(rig.policy.prefix_steps.size() == told.size());
    for (std::size_t i = 0; i < told.size(); ++i)
      if (told[i] >= 0) REQUIRE(rig.policy.prefix_steps[i] == told[i]);
  }
}

}  // namespace

TEST_CASE("randomized schedules keep the lead invariant and pause only when allowed", "[run_episode][property]") {
  int schedules = 0;
  for (int k = 1; k <= 6; ++k)
    for (int w = 1; w <= 3; ++w)
      for (std::uint32_t seed = 0; seed < 70; ++seed) {
        check_schedule(Schedule{k, w, seed * 7919u + static_cast<std::uint32_t>(k * 31 + w)});
        if (seed % 3 == 0) {  // (a third of them: they check more per event)
          check_schedule(Schedule{k, w, seed * 7919u + static_cast<std::uint32_t>(k * 31 + w), true});
          ++schedules;
        }
        ++schedules;
      }
  CHECK(schedules >= 1600);
}
