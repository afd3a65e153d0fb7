// The no-network supervisor of the embedded world, on synthetic records (sensor data only).
#include "spotter/backends/heuristic/tabletop_supervisor.hpp"

#include "co_test.hpp"
#include "support.hpp"

using namespace spotter;

namespace {
ChunkPtr chunk_with(std::vector<GripperEvent> events, double aperture_mm, double gripper, double travel_m) {
  auto c = std::make_shared<ChunkRecord>();
  c->index = 1;
  c->gripper_events = std::move(events);
  ArmTelemetry t;
  t.aperture_mm = aperture_mm;
  t.aperture_start_mm = aperture_mm;
  t.gripper_command = gripper;
  t.achieved_travel_m = travel_m;
  c->arms = {t};
  return c;
}
// A 32 px left-camera frame, a green blob at rows 10..13, cols 20..23.
Frame frame_with_lime() {
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[32 * 32 * 3]());
  for (int y = 10; y < 14; ++y)
    for (int x = 20; x < 24; ++x) {
      pixels[static_cast<std::size_t>((y * 32 + x) * 3 + 1)] = 220;
      pixels[static_cast<std::size_t>((y * 32 + x) * 3 + 0)] = 90;
    }
  Frame f;
  f.images.push_back(NamedImage{"left", Image{32, 32, pixels}});
  return f;
}
template <class T>
T run(task<T> t) {
  asio::io_context context;
  VirtualClock clock(context);
  return test::co_run(clock, std::move(t));
}
}  // namespace

TEST_CASE("the telemetry screener scores an empty closure, a stall and routine motion", "[heuristic]") {
  heuristic::TelemetryScreener screener;
  EpisodeView view;
  const Window empty{
      {chunk_with({GripperEvent{12, GripperEventKind::closed, 0.5, 0, Eigen::Vector3d::Zero()}}, 0.5, 1, 0.02)}};
  auto s = run(screener.screen(empty, view));
  REQUIRE(s);
  CHECK(s->risk == 8);
  CHECK(s->reason == "the gripper closed on nothing (0 mm) at step 12");
  const Window holding{
      {chunk_with({GripperEvent{12, GripperEventKind::closed, 44.0, 0, Eigen::Vector3d::Zero()}}, 44, 1, 0.1)}};
  CHECK(run(screener.screen(holding, view))->risk == 1);
  auto stalled = chunk_with({}, 70, -1, 0.001);
  std::const_pointer_cast<ChunkRecord>(stalled)->arms[0].commanded_translation_m = Eigen::Vector3d(0.1, 0, 0);
  CHECK(run(screener.screen(Window{{stalled}}, view))->risk == 4);
}

TEST_CASE("the vision judge repairs a missed grasp toward the object's pixel, and only then", "[heuristic]") {
  heuristic::VisionJudge judge;
  JudgeInput in;
  in.episode.instruction = "pick up the lime and place it on the plate";
  auto missed = std::const_pointer_cast<ChunkRecord>(
      chunk_with({GripperEvent{12, GripperEventKind::closed, 0.0, 0, Eigen::Vector3d::Zero()}}, 0.0, 1, 0.02));
  missed->frames.push_back(frame_with_lime());
  in.window.chunks = {missed};
  auto d = run(judge.decide(in));
  REQUIRE(d);
  CHECK(d->verdict == Verdict::intervene);
  CHECK(!d->expectation.empty());
  CHECK(std::holds_alternative<Lift>(d->plan.steps.at(0).op));  // no recorded hover pose in this history
  const auto* approach = std::get_if<MoveTo>(&d->plan.steps.at(2).op);
  REQUIRE(approach != nullptr);
  const auto& pixel = std::get<PixelTarget>(approach->target);
  CHECK(pixel.camera == "left");
  CHECK(pixel.row == 11);  // just below the top edge (10 + 2), never past the centroid (11)
  CHECK(pixel.col == 21);
  CHECK(d->plan.steps.size() == 3);        // lift, open, approach ...
  CHECK(d->plan.steps.back().checkpoint);  // ... then a look before the grasp
  // The review after the approach: no wrist image here, so straight down, close, lift.
  SegmentReport reached;
  reached.stop = StopReason::checkpoint;
  ExecutedStep moved;
  moved.step = 3;
  moved.op = "move_to";
  reached.steps.push_back(moved);
  ReviewInput look;
  look.report = &reached;
  look.segments_left = 2;
  look.primitives_left = 5;
  auto grasp = run(judge.review(look));
  REQUIRE(grasp);
  CHECK(grasp->verdict == ReviewVerdict::continue_repair);
  REQUIRE(grasp->next.steps.size() == 3);
  CHECK(std::holds_alternative<MoveBy>(grasp->next.steps[0].op));
  CHECK(std::holds_alternative<Lift>(grasp->next.steps[2].op));
  // The grasp segment ran to completion: fixed, hand back.
  SegmentReport grasped;
  grasped.stop = StopReason::plan_complete;
  look.report = &grasped;
  CHECK(run(judge.review(look))->verdict == ReviewVerdict::fixed);
  // A clipped approach 20 cm short: hops under the 5 cm cap, then the approach point itself.
  auto again = run(judge.decide(in));
  REQUIRE(again);
  SegmentReport clipped;
  clipped.stop = StopReason::target_clipped;
  moved.requested_m = Eigen::Vector3d(0.5, 0.0, 0.1);
  moved.after_m = Eigen::Vector3d(0.3, 0.0, 0.1);
  clipped.steps.push_back(moved);
  look.report = &clipped;
  auto hops = run(judge.review(look));
  REQUIRE(hops);
  REQUIRE(hops->verdict == ReviewVerdict::continue_repair);
  REQUIRE(hops->next.steps.size() == 4);  // ceil((0.20 - 0.075) / 0.045) = 3 hops, then the move
  for (int h = 0; h < 3; ++h) {
    const auto* hop = std::get_if<MoveBy>(&hops->next.steps[static_cast<std::size_t>(h)].op);
    REQUIRE(hop != nullptr);
    CHECK(hop->offset_m.norm() < 0.05);
  }
  CHECK(hops->next.steps.back().checkpoint);
  // After a failed expectation: a different kind of repair (the grasp turned), aimed with the right camera; here
  // the right camera cannot see the lime.
  in.failed_repair_kind = repair_kind(d->plan);
  CHECK(run(judge.decide(in))->verdict == Verdict::giveup);
  Frame both = frame_with_lime();
  both.images.push_back(NamedImage{"right", both.images.front().image});
  missed->frames = {both};
  auto other = run(judge.decide(in));
  REQUIRE(other);
  REQUIRE(other->verdict == Verdict::intervene);
  CHECK(rules::check_repair_kind(repair_kind(other->plan), in.failed_repair_kind));  // a different kind: accepted
  CHECK(std::get<PixelTarget>(std::get<MoveTo>(other->plan.steps.back().op).target).camera == "right");
  missed->frames = {frame_with_lime()};
  // No empty grasp: nothing to do. A drawer task: not something it repairs.
  in.failed_repair_kind = {};
  in.window.chunks = {chunk_with({}, 44.0, 1, 0.1)};
  CHECK(run(judge.decide(in))->verdict == Verdict::ok);
  in.episode.instruction = "open the drawer";
  in.window.chunks = {missed};
  CHECK(run(judge.decide(in))->verdict == Verdict::ok);
}
