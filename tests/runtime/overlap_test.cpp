// Inference overlapped with execution (OverlapOptions), on the virtual clock: exact timelines, the frozen prefix
// d as executed, discarded replies, the seam rules, and the call in flight cancelled by a repair and by the end.
#include <Eigen/Core>
#include <algorithm>

#include "spotter/runtime/run_episode.hpp"
#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;
using std::chrono::milliseconds;

namespace {

// Policy alone, 32/16 chunks at 20 Hz (0.8 s each), 0.9 s per inference, overlap on, observed as a chunk starts.
void overlapped(Rig& rig, int chunks) {
  rig.supervise = false;
  rig.config.step_budget = 16 * chunks;
  rig.config.overlap.enabled = true;
  rig.policy.latency = [](int) { return milliseconds(900); };
}

std::vector<std::pair<duration, duration>> spans(const Rig& rig, EventKind kind) {
  std::vector<std::pair<duration, duration>> out;
  for (const auto* e : rig.events(kind)) out.emplace_back(e->start, e->end);
  return out;
}
using Spans = std::vector<std::pair<duration, duration>>;
std::pair<duration, duration> ms(int start, int end) { return {milliseconds(start), milliseconds(end)}; }

}  // namespace

TEST_CASE("overlapped inference: the next chunk is asked for as this one starts, its frozen rows skipped",
          "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 5);
  rig.policy.takes_prefix = true;
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == 80);
  // Chunk 1 is asked for at the boundary (0.9 s); each later one during its predecessor, 0.1 s after it ended.
  CHECK(spans(rig, EventKind::execution) ==
        Spans{ms(900, 1700), ms(1800, 2600), ms(2700, 3500), ms(3600, 4400), ms(4500, 5300)});
  CHECK(spans(rig, EventKind::seam_wait) == Spans{ms(1700, 1800), ms(2600, 2700), ms(3500, 3600), ms(4400, 4500)});
  const auto inferences = rig.events(EventKind::inference);
  REQUIRE(inferences.size() == 5);  // none asked for after the last chunk: the budget ends with it
  CHECK(!inferences[0]->overlapped);
  for (std::size_t i = 1; i < inferences.size(); ++i) {
    INFO("inference " << i);
    CHECK(inferences[i]->overlapped);
    CHECK(inferences[i]->steps == 16);  // d: chunk i's 16 steps ran while it was asked for
    CHECK(inferences[i]->chunk_first == static_cast<int>(i) + 1);
    CHECK(inferences[i]->start == inferences[i - 1]->end + (i == 1 ? milliseconds(0) : milliseconds(0)));
  }
  CHECK(rig.policy.prefix_steps == std::vector<int>{16, 16, 16, 16});
  CHECK(result.summary.wall_s == 5.3);  // the paper's schedule: 5 x 1.7 = 8.5 s
  CHECK(result.summary.overlapped_inferences == 4);
  CHECK(result.summary.seam_wait_s == Approx(0.4));
  CHECK(result.summary.policy_busy_s == Approx(5.3));
  CHECK(result.summary.chunks_discarded == 0);
  CHECK(result.seams.seams == 4);
}

TEST_CASE("overlapped inference observed mid-chunk: one record per chunk, d = the steps after the observation",
          "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 4);
  rig.config.overlap.observe_before_end_steps = 10;  // 6 steps, observe, 10 steps
  rig.supervise = true;
  rig.config.screening_period_chunks = 1;
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == 64);
  // 0.9 s asked for, 0.3 s head; the next asked for at 1.2 s arrives at 2.1 s, after the 0.5 s tail (1.7 s).
  CHECK(spans(rig, EventKind::execution) == Spans{ms(900, 1700), ms(2100, 2900), ms(3300, 4100), ms(4500, 5300)});
  CHECK(rig.env.execute_calls() == 7);  // the last chunk in one call: nothing is asked for after it
  for (const auto* e : rig.events(EventKind::inference))
    if (e->overlapped) CHECK(e->steps == 10);
  // The screener saw each chunk once, as one record of 16 steps.
  std::vector<int> seen;
  for (const auto& w : rig.screener.windows)
    for (const auto& c : w.chunks) {
      seen.push_back(c->index);
      CHECK(c->steps() == 16);
      CHECK(c->end_step - c->first_step == 16);
    }
  CHECK(seen == std::vector<int>{1, 2, 3});
  CHECK(result.unchecked_chunks == std::vector<int>{4});  // the budget ended the episode with it
  // Waits of 0.4 s = 8 steps at the prefix's rate: the limit, not over it.
  CHECK(result.summary.chunks_discarded == 0);
}

TEST_CASE("a reply taken later than overlap.max_wait_steps is discarded and asked again, and in a row they end it",
          "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 10);
  rig.config.overlap.max_wait_steps = 1;  // the 0.1 s wait is 2 steps
  rig.config.overlap.max_discards = 3;
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::stale_chunks);
  CHECK(result.end_detail.find("3 overlapped replies in a row") != std::string::npos);
  const auto discarded = rig.events(EventKind::chunk_discarded);
  REQUIRE(discarded.size() == 3);
  CHECK(discarded[0]->detail.find("2 steps after its frozen prefix of 16") != std::string::npos);
  CHECK(discarded[0]->start == milliseconds(1800));
  // A discarded reply is never executed: chunks 2 and 3 ran from replies asked for at their boundary.
  CHECK(spans(rig, EventKind::execution) == Spans{ms(900, 1700), ms(2700, 3500), ms(4500, 5300)});
  CHECK(result.steps_used == 48);
  CHECK(result.summary.chunks_discarded == 3);
}

TEST_CASE("one discard is asked again and the episode goes on", "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 4);
  rig.policy.latency = [](int call) { return milliseconds(call == 2 ? 1500 : 700); };  // one slow reply
  rig.config.overlap.max_wait_steps = 4;
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == 64);
  REQUIRE(rig.events(EventKind::chunk_discarded).size() == 1);
  // 1: 0.7-1.5; 2 (asked 0.7 s into chunk 1, arrives at 2.2 s: 14 steps late) discarded, asked again: 2.2-2.9 +
  // 0.8; 3 overlapped (0.7 s < 0.8 s: no wait); 4 likewise.
  CHECK(spans(rig, EventKind::execution) == Spans{ms(700, 1500), ms(2900, 3700), ms(3700, 4500), ms(4500, 5300)});
  CHECK(rig.events(EventKind::seam_wait).size() == 1);  // only for the slow one (no wait when a reply is early)
}

TEST_CASE("the seam rules: hold goes on from row d as it is, blend fades it in from the last executed action",
          "[run_episode][overlap]") {
  auto run = [](SeamRule rule) {
    Rig rig;
    overlapped(rig, 3);
    rig.config.overlap.seam = rule;
    rig.config.overlap.blend_steps = 4;
    rig.policy.actions = [](int call) { return Eigen::MatrixXd::Constant(32, 7, 0.1 * call); };  // a jump of 0.1
    return rig.run().seams;
  };
  const SeamStats hold = run(SeamRule::hold);
  const SeamStats blend = run(SeamRule::blend);
  const double columns = std::sqrt(6.0);  // the motion columns of one arm (its gripper left out)
  CHECK(hold.seams == 2);
  CHECK(hold.jump_mean == Approx(0.1 * columns));
  CHECK(hold.inside_change_median == 0.0);
  CHECK(blend.seams == 2);
  CHECK(blend.jump_mean == Approx(0.02 * columns));  // 1/5 of the way at the first blended row
  CHECK(blend.jump_max == Approx(0.02 * columns));
  CHECK(blend.inside_change_median == 0.0);  // 15 steps per chunk, 4 of them (0.02 each) blended
}

TEST_CASE("a policy conditioned on the prefix gets no seam rule: its rows continue from the prefix",
          "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 3);
  rig.policy.takes_prefix = true;
  rig.policy.actions = [](int call) { return Eigen::MatrixXd::Constant(32, 7, 0.1 * call); };
  const auto result = rig.run();
  // Its chunk copies the prefix into rows 0..15 and starts row 16 at its own level: the same jump as hold.
  CHECK(result.seams.jump_mean == Approx(0.1 * std::sqrt(6.0)));
  CHECK(rig.policy.prefix_steps == std::vector<int>{16, 16});
}

TEST_CASE("a repair cancels the inference in flight, and the chunk after it is asked for at the boundary",
          "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 8);
  rig.supervise = true;
  rig.config.screening_period_chunks = 1;
  rig.config.step_budget = 8 * 16 + 10;
  rig.screener.risk = [](const Window& w) { return w.first_index() == 2 ? 7 : 0; };
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.judge.latency = [](int) { return milliseconds(500); };  // the verdict comes while chunk 3 executes
  rig.judge.decide_fn = spotter::test::lift_then_held;
  const auto result = rig.run();
  REQUIRE(result.interventions == 1);
  const auto pause = rig.events(EventKind::repair_pause);
  REQUIRE(pause.size() == 1);
  int cancelled = 0;
  for (const auto* e : rig.events(EventKind::inference)) {
    if (!e->cancelled) continue;
    ++cancelled;
    CHECK(e->overlapped);
    CHECK(e->detail.find("a repair takes over") != std::string::npos);
    CHECK(e->end <= pause[0]->start);  // it returned before the repair moved anything
  }
  CHECK(cancelled == 1);
  // The first policy inference after the repair is asked for at the boundary, not overlapped.
  for (const auto* e : rig.events(EventKind::inference))
    if (e->start >= pause[0]->end && !e->in_repair) {
      CHECK(!e->overlapped);
      break;
    }
  for (const auto& e : rig.trace.events()) CHECK(!e.open);
}

TEST_CASE("the episode's end cancels the inference in flight and waits for it", "[run_episode][overlap]") {
  Rig rig;
  overlapped(rig, 10);
  rig.done = [&] { return rig.env.execute_calls() >= 3; };
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::terminated);
  const auto inferences = rig.events(EventKind::inference);
  REQUIRE(inferences.size() == 4);  // the 4th was asked for while chunk 3 ran
  CHECK(inferences.back()->cancelled);
  CHECK(inferences.back()->detail.find("cancelled: the episode ended") != std::string::npos);
  const TraceEvent& end = rig.trace.events().back();
  CHECK(end.kind == EventKind::episode_end);
  CHECK(inferences.back()->end <= end.end);
  CHECK(end.start == milliseconds(3500));  // when chunk 3 ended: the call was cut at once
  CHECK(rig.policy.calls() == 4);
}

TEST_CASE("overlap settings are checked", "[run_episode][overlap]") {
  EpisodeConfig c = make_config({.task_id = "t", .instruction = "i", .step_budget = 100});
  c.overlap.enabled = true;
  c.overlap.blend_steps = 0;
  auto v = validate(c);
  REQUIRE(!v);
  CHECK(v.error().message.find("overlap.blend_steps") != std::string::npos);
  c.overlap.blend_steps = 4;
  c.overlap.max_discards = 0;
  CHECK(validate(c).error().message.find("overlap.max_discards") != std::string::npos);
  c.overlap.max_discards = 3;
  c.overlap.observe_before_end_steps = -1;
  CHECK(validate(c).error().message.find("overlap.observe_before_end_steps") != std::string::npos);
}
