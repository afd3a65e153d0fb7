// The no-network supervisor of the embedded world, on synthetic records (sensor data only).
#include "spotter/backends/heuristic/tabletop_supervisor.hpp"

#include <array>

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
// Paints rows [y0, y1) x cols [x0, x1) of a black 32 px RGB image.
void paint(std::uint8_t* pixels, int y0, int y1, int x0, int x1, std::array<std::uint8_t, 3> rgb) {
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x)
      for (std::size_t c = 0; c < 3; ++c) pixels[static_cast<std::size_t>((y * 32 + x) * 3) + c] = rgb[c];
}
std::shared_ptr<std::uint8_t[]> black_image() {
  return std::shared_ptr<std::uint8_t[]>(new std::uint8_t[32 * 32 * 3]());
}
// A 32 px left-camera frame of those pixels.
Frame left_frame(std::shared_ptr<std::uint8_t[]> pixels) {
  Frame f;
  f.images.push_back(NamedImage{"left", Image{32, 32, std::move(pixels)}});
  return f;
}
// A 32 px left-camera frame, a green blob at rows 10..13, cols 20..23.
Frame frame_with_lime() {
  auto pixels = black_image();
  paint(pixels.get(), 10, 14, 20, 24, {90, 220, 0});
  return left_frame(pixels);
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
  in.episode.instruction = "pick up the green lime and place it on the white plate";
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
  moved.requested_m = moved.after_m = Eigen::Vector3d(0.5, 0.0, 0.09);  // depth put the top 3 cm below it
  reached.steps.push_back(moved);
  ReviewInput look;
  look.report = &reached;
  look.segments_left = 2;
  look.primitives_left = 5;
  auto grasp = run(judge.review(look));
  REQUIRE(grasp);
  CHECK(grasp->verdict == ReviewVerdict::continue_repair);
  // From 9 cm down to the grasp height the 6 cm top gives (half of it, no lower than 3.5 cm): one 5.5 cm move
  // (within the relaxed 8 cm radius of where the hand is), close, lift.
  REQUIRE(grasp->next.steps.size() == 3);
  const auto* down = std::get_if<MoveBy>(&grasp->next.steps[0].op);
  REQUIRE(down != nullptr);
  CHECK(down->offset_m.z() == Approx(-0.055));
  CHECK(std::holds_alternative<SetGripper>(grasp->next.steps[1].op));
  CHECK(std::holds_alternative<Lift>(grasp->next.steps[2].op));
  // The grasp segment ran to completion: fixed, hand back.
  SegmentReport grasped;
  grasped.stop = StopReason::plan_complete;
  look.report = &grasped;
  CHECK(run(judge.review(look))->verdict == ReviewVerdict::fixed);
  // A clipped approach 20 cm short: hops within the relaxed radius, then the approach point itself.
  auto again = run(judge.decide(in));
  REQUIRE(again);
  SegmentReport clipped;
  clipped.stop = StopReason::target_clipped;
  moved.requested_m = Eigen::Vector3d(0.5, 0.0, 0.1);
  moved.after_m = Eigen::Vector3d(0.3, 0.0, 0.1);
  clipped.steps.push_back(moved);
  look.report = &clipped;
  look.primitives_left = 4;  // too few for 3 hops, the move and a grasp: it gives up rather than stop half-way
  CHECK(run(judge.review(look))->verdict == ReviewVerdict::giveup);
  REQUIRE(run(judge.decide(in)));
  look.primitives_left = 8;  // room for the hops, the move, and the grasp after a look
  auto hops = run(judge.review(look));
  REQUIRE(hops);
  REQUIRE(hops->verdict == ReviewVerdict::continue_repair);
  // No recorded position nearer: ceil((0.20 - 0.065) / 0.058) = 3 hops of 5.8 cm, then the approach point.
  REQUIRE(hops->next.steps.size() == 4);
  Eigen::Vector3d from = moved.after_m;
  for (const auto& step : hops->next.steps) {
    const auto& to = std::get<Eigen::Vector3d>(std::get<MoveTo>(step.op).target);
    CHECK((to - from).norm() < 0.068);  // within the relaxed radius, even from 1.2 cm short of the last target
    from = to;
  }
  CHECK(from == moved.requested_m);
  CHECK(hops->next.steps.back().checkpoint);
  // After a failed expectation: a different kind of repair (the grasp turned), aimed with the left camera again.
  in.failed_repair_kind = repair_kind(d->plan);
  auto other = run(judge.decide(in));
  REQUIRE(other);
  REQUIRE(other->verdict == Verdict::intervene);
  CHECK(rules::check_repair_kind(repair_kind(other->plan), in.failed_repair_kind));  // a different kind: accepted
  CHECK(std::any_of(other->plan.steps.begin(), other->plan.steps.end(),
                    [](const Step& s) { return std::holds_alternative<RotateWrist>(s.op); }));
  // No green in the camera: it gives up rather than guess.
  missed->frames.front().images.front().image = Image{32, 32, black_image()};
  in.failed_repair_kind = {};
  CHECK(run(judge.decide(in))->verdict == Verdict::giveup);
  missed->frames = {frame_with_lime()};
  // No empty grasp: nothing to do. An instruction without a colour word: nothing it can look for.
  in.window.chunks = {chunk_with({}, 44.0, 1, 0.1)};
  CHECK(run(judge.decide(in))->verdict == Verdict::ok);
  in.episode.instruction = "push the drawer closed";
  in.window.chunks = {missed};
  CHECK(run(judge.decide(in))->verdict == Verdict::ok);
}

namespace {
// A 32 px left-camera frame: a white plate at rows 20..27, cols 4..15, and a green blob at (row0.., col0..).
Frame frame_with_plate_and_lime(int row0, int col0) {
  auto pixels = black_image();
  paint(pixels.get(), 20, 28, 4, 16, {240, 240, 240});
  paint(pixels.get(), row0, row0 + 4, col0, col0 + 4, {90, 220, 30});
  return left_frame(pixels);
}
}  // namespace

TEST_CASE("a drop in the air is flagged twice and repaired, unless the object lies on the place", "[heuristic]") {
  // The gripper opened 15 cm above the table with 40 mm in it (a drop), then the hand stays open.
  auto drop = std::const_pointer_cast<ChunkRecord>(chunk_with(
      {GripperEvent{40, GripperEventKind::opened, 70.0, 0, Eigen::Vector3d(0.5, 0.0, 0.15)}}, 40.0, -1, 0.05));
  std::const_pointer_cast<ChunkRecord>(drop)->arms[0].aperture_mm = 70;
  auto after = std::const_pointer_cast<ChunkRecord>(chunk_with({}, 70.0, -1, 0.02));
  after->index = 2;
  heuristic::TelemetryScreener screener;
  const std::vector<ChunkPtr> history{drop, after};
  EpisodeView view;
  view.history = history;
  auto first = run(screener.screen(Window{{drop}}, view));
  REQUIRE(first);
  CHECK(first->risk == 7);
  CHECK(first->reason == "the gripper let go of something 15 cm above the table at step 40");
  auto second = run(screener.screen(Window{{after}}, view));  // the next check flags again: the judge's two flags
  REQUIRE(second);
  CHECK(second->risk == 7);
  // A placement (opened 7 cm above the table) is routine.
  auto place = chunk_with({GripperEvent{40, GripperEventKind::opened, 70.0, 0, Eigen::Vector3d(0.5, 0.0, 0.07)}}, 40.0,
                          -1, 0.05);
  CHECK(run(screener.screen(Window{{place}}, EpisodeView{}))->risk == 1);

  heuristic::VisionJudge judge;
  JudgeInput in;
  in.episode.instruction = "pick up the green lime and place it on the white plate";
  in.episode.history = history;
  after->frames = {frame_with_plate_and_lime(4, 24)};  // the lime lies far from the plate
  in.window.chunks = {after};
  auto d = run(judge.decide(in));
  REQUIRE(d);
  CHECK(d->verdict == Verdict::intervene);
  CHECK(d->diagnosis.find("premature release") != std::string::npos);
  CHECK(std::holds_alternative<PixelTarget>(std::get<MoveTo>(d->plan.steps.back().op).target));
  after->frames = {frame_with_plate_and_lime(19, 8)};  // its bottom edge on the plate: it was placed after all
  auto placed = run(judge.decide(in));
  REQUIRE(placed);
  CHECK(placed->verdict == Verdict::ok);
}

TEST_CASE("colour words map to hue ranges, and segmentation takes the largest region", "[heuristic]") {
  const auto words = heuristic::colours_in("take the green lime out of the bowl and place it on the white plate");
  REQUIRE(words.size() == 2);
  CHECK(words[0].word == "green");
  CHECK(words[1].word == "white");
  CHECK(heuristic::colours_in("push the drawer closed").empty());
  CHECK(heuristic::colours_in("the reddish box").empty());                                       // whole words only
  CHECK(heuristic::matches(heuristic::colour_words[0], heuristic::to_hsv(230, 30, 25)));         // red
  CHECK(heuristic::matches(heuristic::colour_words[0], heuristic::to_hsv(230, 25, 60)));         // red past 345 deg
  CHECK_FALSE(heuristic::matches(heuristic::colour_words[0], heuristic::to_hsv(230, 120, 30)));  // orange
  CHECK_FALSE(heuristic::matches(heuristic::colour_words[0], heuristic::to_hsv(158, 128, 97)));  // a wooden table
  const Frame f = frame_with_plate_and_lime(4, 24);
  const auto green = heuristic::segment(f.images[0].image, words[0]);
  REQUIRE(green.size() == 1);
  CHECK(green[0].pixels == 16);
  CHECK(green[0].row == Approx(5.5));
  const auto white = heuristic::segment(f.images[0].image, words[1]);
  REQUIRE(white.size() == 1);
  CHECK(white[0].pixels == 96);
}

TEST_CASE("a bimanual instruction gives each arm its clause's target, and the judge repairs the arm that missed",
          "[heuristic]") {
  const std::string instruction =
      "hold the drawer open by its yellow handle with the left arm and put the red cube in it with the right arm";
  const auto targets = heuristic::arm_targets(instruction);
  REQUIRE(targets.size() == 2);
  REQUIRE(targets[0]);
  CHECK(targets[0]->colour.word == "yellow");
  CHECK(targets[0]->handle);
  REQUIRE(targets[1]);
  CHECK(targets[1]->colour.word == "red");
  CHECK_FALSE(targets[1]->handle);
  const auto one = heuristic::arm_targets("take the green lime out of the bowl and place it on the white plate");
  REQUIRE(one.size() == 1);  // no arm named: one target, arm 0's (its first colour word)
  CHECK(one[0]->colour.word == "green");

  // The left arm holds the handle (14 mm); the right arm closed on nothing: the right arm is repaired.
  auto c = std::make_shared<ChunkRecord>();
  c->index = 1;
  ArmTelemetry left, right;
  left.gripper_command = right.gripper_command = 1;
  left.aperture_mm = left.aperture_start_mm = 14;
  right.aperture_mm = 0, right.aperture_start_mm = 70;
  c->arms = {left, right};
  c->start_pose = c->end_pose = {Eigen::Isometry3d::Identity(), Eigen::Isometry3d::Identity()};
  c->gripper_events = {GripperEvent{12, GripperEventKind::closed, 0.0, 1, Eigen::Vector3d(0.5, -0.1, 0.04)}};
  auto pixels = black_image();
  paint(pixels.get(), 20, 24, 8, 12, {220, 0, 0});  // a red region in the left camera
  c->frames.push_back(left_frame(pixels));

  heuristic::TelemetryScreener screener;
  EpisodeView view;
  view.instruction = instruction;
  auto s = run(screener.screen(Window{{c}}, view));
  REQUIRE(s);
  CHECK(s->risk == 8);
  CHECK(s->reason == "the gripper of arm 1 closed on nothing (0 mm) at step 12");

  heuristic::VisionJudge judge;
  JudgeInput in;
  in.episode.instruction = instruction;
  in.window.chunks = {c};
  auto d = run(judge.decide(in));
  REQUIRE(d);
  REQUIRE(d->verdict == Verdict::intervene);
  CHECK_THAT(d->diagnosis,
             Catch::Contains("missed grasp") && Catch::Contains("(arm 1, the right)") && Catch::Contains("red region"));
  REQUIRE_FALSE(d->plan.steps.empty());
  for (const auto& step : d->plan.steps) CHECK(step.arm == 1);  // every primitive moves the right arm

  // The same chunk with the left arm's closure on nothing too: the left arm (arm 0) comes first, its handle.
  c->arms[0].aperture_mm = 0;
  c->gripper_events.push_back(GripperEvent{10, GripperEventKind::closed, 0.0, 0, Eigen::Vector3d(0.7, 0.34, 0.06)});
  paint(pixels.get(), 2, 5, 24, 28, {230, 200, 0});  // a yellow region too
  heuristic::VisionJudge judge_again;
  auto both = run(judge_again.decide(in));
  REQUIRE(both);
  REQUIRE(both->verdict == Verdict::intervene);
  CHECK_THAT(both->diagnosis, Catch::Contains("missed handle") && Catch::Contains("(arm 0, the left)"));
  for (const auto& step : both->plan.steps) CHECK(step.arm == 0);
}

TEST_CASE("letting go of the handle a few cm into the pull is flagged twice and repaired, a full pull is not",
          "[heuristic]") {
  const std::string instruction = "open the drawer by its yellow handle";
  // Chunk 1 closes on the handle at x = 0.74 m (14 mm: the bar); chunk 2 opens the hand at `opened_x`.
  const auto pull = [&](double opened_x) {
    auto grasp = std::make_shared<ChunkRecord>();
    grasp->index = 1;
    ArmTelemetry closed;
    closed.gripper_command = 1, closed.aperture_start_mm = 70, closed.aperture_mm = 14;
    grasp->arms = {closed};
    grasp->gripper_events = {GripperEvent{10, GripperEventKind::closed, 14.0, 0, Eigen::Vector3d(0.74, 0.34, 0.065)}};
    auto let_go = std::make_shared<ChunkRecord>();
    let_go->index = 2;
    ArmTelemetry opened;
    opened.gripper_command = -1, opened.aperture_start_mm = 14, opened.aperture_mm = 70;
    let_go->arms = {opened};
    let_go->gripper_events = {
        GripperEvent{40, GripperEventKind::opened, 70.0, 0, Eigen::Vector3d(opened_x, 0.34, 0.065)}};
    auto after = std::make_shared<ChunkRecord>();
    after->index = 3;
    after->arms = {opened};
    after->arms[0].aperture_start_mm = 70;
    auto pixels = black_image();
    paint(pixels.get(), 4, 12, 20, 22, {230, 190, 0});  // the handle, yellow, in the left camera
    after->frames.push_back(left_frame(pixels));
    return std::vector<ChunkPtr>{grasp, let_go, after};
  };
  heuristic::TelemetryScreener screener;
  heuristic::VisionJudge judge;
  {
    const auto history = pull(0.68);  // 6 cm
    EpisodeView view;
    view.instruction = instruction;
    view.history = history;
    auto first = run(screener.screen(Window{{history[1]}}, view));
    REQUIRE(first);
    CHECK(first->risk == 7);
    CHECK(first->reason == "the gripper let go of the handle 6 cm into the pull at step 40");
    auto second = run(screener.screen(Window{{history[2]}}, view));
    REQUIRE(second);
    CHECK(second->risk == 7);
    CHECK(second->reason == "the hand is still open since it let go of the handle 6 cm into the pull");
    JudgeInput in;
    in.episode = view;
    in.window.chunks = {history[2]};
    auto d = run(judge.decide(in));
    REQUIRE(d);
    CHECK(d->verdict == Verdict::intervene);
    CHECK_THAT(d->diagnosis, Catch::StartsWith("stopped short: the hand let go of the handle 6 cm into the pull"));
    CHECK_THAT(d->expectation, Catch::Contains("holds the yellow handle"));
  }
  {
    const auto history = pull(0.56);  // 18 cm: a full pull
    EpisodeView view;
    view.instruction = instruction;
    view.history = history;
    CHECK(run(screener.screen(Window{{history[1]}}, view))->risk == 1);
    JudgeInput in;
    in.episode = view;
    in.window.chunks = {history[2]};
    auto d = run(judge.decide(in));
    REQUIRE(d);
    CHECK(d->verdict == Verdict::ok);
  }
}
