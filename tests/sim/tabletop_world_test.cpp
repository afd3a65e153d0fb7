#include "spotter/backends/sim/tabletop_world.hpp"

#include <catch2/catch.hpp>

#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/primitives/back_projection.hpp"
#include "spotter/runtime/run.hpp"

using namespace spotter;
using namespace spotter::sim;

namespace {
using Action = Eigen::Matrix<double, 7, 1>;

std::unique_ptr<TabletopWorld> make(std::string_view task, std::uint64_t seed = 256, bool render = false) {
  auto spec = find_task(task);
  REQUIRE(spec);
  WorldOptions options;
  options.render = render;
  auto world = TabletopWorld::create(*spec, seed, options);
  REQUIRE(world);
  return std::move(*world);
}

// Servo one arm's end effector to a point with its gripper held, like a scripted controller would; another arm
// holds its pose and its gripper command.
void move_arm(TabletopWorld& w, int arm, const Eigen::Vector3d& target, double gripper, int max_steps = 80,
              double speed = 0.4) {
  for (int i = 0; i < max_steps; ++i) {
    const Eigen::Vector3d error = target - w.arm(arm).ee_pose.translation();
    if (error.norm() < 0.004) break;
    Eigen::VectorXd a = Eigen::VectorXd::Zero(7 * w.arm_count());
    for (int k = 0; k < w.arm_count(); ++k) a[7 * k + 6] = w.gripper_command(k);
    a.segment<3>(7 * arm) = (error / TabletopWorld::translation_scale_m).cwiseMax(-speed).cwiseMin(speed);
    a[7 * arm + 6] = gripper;
    w.step_arms(a);
  }
}
// One arm's gripper set, every arm held still, for `steps` steps.
void grip(TabletopWorld& w, int arm, double gripper, int steps) {
  Eigen::VectorXd a = Eigen::VectorXd::Zero(7 * w.arm_count());
  for (int k = 0; k < w.arm_count(); ++k) a[7 * k + 6] = k == arm ? gripper : w.gripper_command(k);
  for (int i = 0; i < steps; ++i) w.step_arms(a);
}
// Every arm held still, each keeping its gripper command.
void hold_arms(TabletopWorld& w, int steps) { grip(w, 0, w.gripper_command(0), steps); }

// The same for arm 0 (the only one on a one-arm task).
void move_to(TabletopWorld& w, const Eigen::Vector3d& target, double gripper, int max_steps = 80, double speed = 0.4) {
  move_arm(w, 0, target, gripper, max_steps, speed);
}
void hold(TabletopWorld& w, double gripper, int steps) { grip(w, 0, gripper, steps); }
double grasp_height(std::string_view object) { return object == "can" ? 0.045 : 0.035; }

// Approach from above, descend, close, lift by 15 cm. Returns how far the object rose [m].
double scripted_grasp(TabletopWorld& w, std::string_view object,
                      const Eigen::Vector2d& offset = Eigen::Vector2d::Zero()) {
  const Eigen::Vector3d start = w.object_position(object);
  Eigen::Vector3d above(start.x() + offset.x(), start.y() + offset.y(), 0.15);
  move_to(w, above, -1);
  move_to(w, Eigen::Vector3d(above.x(), above.y(), grasp_height(object)), -1);
  hold(w, 1, 12);
  move_to(w, Eigen::Vector3d(above.x(), above.y(), grasp_height(object) + 0.15), 1);
  hold(w, 1, 20);  // and keep holding it
  return w.object_position(object).z() - start.z();
}
}  // namespace

TEST_CASE("a scripted grasp lifts each object at least 10 cm and holds it", "[sim]") {
  for (const char* task : {"PickLimeToPlate", "PickCubeToPlate", "PickCanToPlate", "PickLimeFromBowlToPlate"}) {
    INFO(task);
    auto world = make(task);
    const std::string object = world->task().object;
    const double rise = scripted_grasp(*world, object);
    CHECK(rise >= 0.10);
    CHECK(world->object_held(object));
    CHECK(world->arm().aperture_mm > 30);  // the fingers rest on the object, not on each other
  }
}

TEST_CASE("a grasp offset by 6 cm misses and the gripper closes on nothing", "[sim]") {
  auto world = make("PickLimeToPlate");
  const double rise = scripted_grasp(*world, "lime", Eigen::Vector2d(0.06, 0.0));
  CHECK(rise < 0.01);
  CHECK_FALSE(world->object_held("lime"));
  CHECK(world->arm().aperture_mm < 12);
}

TEST_CASE("the oracle: placed and released on the plate is success, held above it, or beside it, is not", "[sim]") {
  auto world = make("PickCubeToPlate");
  TabletopOracle oracle(*world);
  CHECK_FALSE(oracle.task_succeeded());
  REQUIRE(scripted_grasp(*world, "cube") > 0.1);
  const Eigen::Vector3d plate = world->plate_position();
  move_to(*world, Eigen::Vector3d(plate.x(), plate.y(), 0.2), 1);
  CHECK_FALSE(oracle.task_succeeded());  // held above the plate
  move_to(*world, Eigen::Vector3d(plate.x(), plate.y(), 0.06), 1);
  hold(*world, -1, 15);
  move_to(*world, Eigen::Vector3d(plate.x(), plate.y(), 0.2), -1);
  hold(*world, -1, 10);
  CHECK(oracle.task_succeeded());

  auto beside = make("PickCubeToPlate");
  REQUIRE(scripted_grasp(*beside, "cube") > 0.1);
  const Eigen::Vector3d p = beside->plate_position();
  move_to(*beside, Eigen::Vector3d(p.x() - 0.15, p.y(), 0.06), 1);
  hold(*beside, -1, 25);
  CHECK_FALSE(TabletopOracle(*beside).task_succeeded());
}

TEST_CASE("the drawer opens and closes past its thresholds when pulled by the handle", "[sim]") {
  auto world = make("OpenDrawer");
  CHECK(world->drawer_opening_m() < 0.01);
  const Eigen::Vector3d handle = world->handle_position();
  move_to(*world, Eigen::Vector3d(handle.x(), handle.y(), 0.2), -1);
  move_to(*world, Eigen::Vector3d(handle.x(), handle.y(), handle.z() + 0.005), -1);
  hold(*world, 1, 12);
  // 1 cm per step: the fingers hold the bar by friction (at 2 cm per step it slips, as the policy's slips do).
  move_to(*world, Eigen::Vector3d(handle.x() - 0.18, handle.y(), handle.z() + 0.005), 1, 120, 0.2);
  CHECK(world->drawer_opening_m() > 0.12);
  CHECK(TabletopOracle(*world).task_succeeded());

  auto closing = make("CloseDrawer");
  CHECK_FALSE(TabletopOracle(*closing).task_succeeded());
  const Eigen::Vector3d h = closing->handle_position();
  move_to(*closing, Eigen::Vector3d(h.x() - 0.04, h.y(), 0.2), -1);
  move_to(*closing, Eigen::Vector3d(h.x() - 0.04, h.y(), h.z()), -1);
  move_to(*closing, Eigen::Vector3d(h.x() + 0.2, h.y(), h.z()), -1, 120);  // push it shut
  CHECK(TabletopOracle(*closing).task_succeeded());
}

TEST_CASE("one TASK:SEED:EPISODE is one scene, and the same actions give the same trajectory", "[sim]") {
  auto a = make("PickCanToPlate", environment_seed(500, 3));
  auto b = make("PickCanToPlate", environment_seed(500, 3));
  auto c = make("PickCanToPlate", environment_seed(500, 4));
  CHECK(a->object_position("can") == b->object_position("can"));
  CHECK(a->object_position("can") != c->object_position("can"));
  scripted_grasp(*a, "can");
  scripted_grasp(*b, "can");
  CHECK(a->object_position("can") == b->object_position("can"));
  CHECK(a->snapshot() == b->snapshot());
  const auto saved = a->snapshot();
  hold(*a, -1, 30);
  a->restore(saved);
  const auto again = a->snapshot();
  REQUIRE(again.size() == saved.size());
  for (std::size_t i = 0; i < saved.size(); ++i) {
    INFO("state element " << i);
    CHECK(std::abs(again[i] - saved[i]) < 1e-12);  // quaternions are renormalised by MuJoCo (1 ulp)
  }
}

TEST_CASE("back-projecting the rendered pixel of a known point with the rendered depth lands within 1 cm",
          "[sim][render]") {
  auto world = make("PickCubeToPlate", 256, true);
  // Known points no object hides in this scene: the centre of the cube's top face, the plate's centre, and a
  // bare table point below the wrist camera.
  const Eigen::Vector3d cube = world->object_position("cube");
  const std::vector<Eigen::Vector3d> points = {cube + Eigen::Vector3d(0, 0, 0.02), world->plate_position(),
                                               Eigen::Vector3d(0.60, 0.0, 0.0)};
  for (const char* camera : TabletopWorld::cameras) {
    auto view = world->render(camera);
    REQUIRE(view);
    auto model = world->camera_model(camera);
    REQUIRE(model);
    int checked = 0;
    for (const auto& point : points) {
      const auto pixel = project(*model, point);
      if (!pixel || pixel->row < 0 || pixel->col < 0 || pixel->row > model->height - 1 || pixel->col > model->width - 1)
        continue;  // not in this camera's view
      auto back = back_project_pixel(*model, view->depth, static_cast<int>(std::lround(pixel->row)),
                                     static_cast<int>(std::lround(pixel->col)));
      REQUIRE(back);
      INFO(camera << " point " << point.transpose() << " back " << back->transpose());
      CHECK((*back - point).norm() < 0.01);
      ++checked;
    }
    CHECK(checked >= 1);
  }
}

TEST_CASE("the VLM montage shows every object at least 24 px across in the left and right tiles", "[sim][montage]") {
  // Measured, not assumed: each object's apparent diameter (its size over its depth, times the focal length) in
  // the source image, times the tile's scale over the crop. Never given to a supervisor.
  const std::vector<std::pair<std::string, double>> objects{{"lime", 0.05}, {"cube", 0.04}, {"can", 0.044}};
  double smallest = 1e9, largest = 0;
  for (int image_px : {128, 256})
    for (const auto& task : builtin_tasks()) {
      if (task.kind != TaskKind::pick_place) continue;
      for (std::uint64_t seed = 0; seed < 4; ++seed) {
        WorldOptions options;
        options.image_px = image_px;
        auto world = TabletopWorld::create(task, environment_seed(500, seed), options);
        REQUIRE(world);
        const MontageLayout layout = vlm_montage_layout(**world);
        for (std::size_t row = 0; row < 2; ++row) {  // left, right (the wrist camera's view changes as it moves)
          auto model = (*world)->camera_model(layout.cameras[row]);
          REQUIRE(model);
          const CropBox crop = layout.crops.at(row);  // the whole image once the region fills it
          const double scale = layout.tile_width / ((crop.x1 - crop.x0) * model->width);
          for (const auto& [name, size_m] : objects) {
            const auto p = project(*model, (*world)->object_position(name));
            REQUIRE(p);
            INFO(task.id << " " << layout.cameras[row] << " " << name << " at " << p->row << ", " << p->col);
            CHECK(p->col >= crop.x0 * model->width);  // inside the crop
            CHECK(p->col <= crop.x1 * model->width);
            CHECK(p->row >= crop.y0 * model->height);
            CHECK(p->row <= crop.y1 * model->height);
            const double across_px = size_m * model->intrinsics(0, 0) / p->depth_m * scale;
            smallest = std::min(smallest, across_px);
            largest = std::max(largest, across_px);
          }
        }
      }
    }
  WARN("objects in the VLM montage's left/right tiles: " << smallest << " to " << largest << " px across");
  CHECK(smallest >= 24);
}

namespace {
/// RepairContext test double for the executor on the world: a budget, a history, no act chunks.
class WorldRepairContextDouble final : public RepairContext {
 public:
  std::int64_t counted = 0;
  std::vector<ChunkPtr> chunks;
  std::int64_t remaining_steps() const override { return 500 - counted; }
  void count_steps(std::int64_t steps) override { counted += steps; }
  bool episode_should_end() override { return counted >= 500; }
  task<result<ChunkPtr>> act_chunk() override { co_return fail(errc::invalid_input, "no act chunks here"); }
  int intervention_index() const override { return 1; }
  std::span<const Eigen::Isometry3d> takeover_pose() const override { return {}; }
  std::span<const ChunkPtr> history() const override { return chunks; }
};
}  // namespace

TEST_CASE("the bimanual world: each arm on its own columns, the drawer held open takes the cube, released it shuts",
          "[sim][bimanual]") {
  auto world = make("PutCubeInDrawer");
  TabletopWorld& w = *world;
  REQUIRE(w.arm_count() == 2);
  const Eigen::Vector3d left0 = w.arm(0).ee_pose.translation(), right0 = w.arm(1).ee_pose.translation();
  CHECK(left0.y() > right0.y() + 0.2);  // arm 0 is the left arm (+y), by the drawer

  // A 7-D action drives arm 0 only; 14 columns drive both.
  Action a = Action::Zero();
  a[0] = 0.4;
  a[6] = -1;
  for (int i = 0; i < 5; ++i) w.step(a);
  CHECK(w.arm(0).ee_pose.translation().x() - left0.x() > 0.08);
  CHECK((w.arm(1).ee_pose.translation() - right0).norm() < 0.002);
  move_arm(w, 1, right0 + Eigen::Vector3d(0, 0, -0.05), -1);
  CHECK((w.arm(1).ee_pose.translation() - right0 - Eigen::Vector3d(0, 0, -0.05)).norm() < 0.006);
  CHECK(w.arm(0).ee_pose.translation().x() - left0.x() > 0.08);  // arm 0 held where it was

  // The left arm grasps the handle and pulls the drawer open (1 cm per step), then holds it.
  const Eigen::Vector3d handle = w.handle_position();
  move_arm(w, 0, Eigen::Vector3d(handle.x(), handle.y(), 0.15), -1);
  move_arm(w, 0, Eigen::Vector3d(handle.x(), handle.y(), handle.z() + 0.005), -1);
  grip(w, 0, 1, 12);
  move_arm(w, 0, Eigen::Vector3d(handle.x() - 0.18, handle.y(), handle.z() + 0.005), 1, 120, 0.2);
  hold_arms(w, 20);
  CHECK(w.drawer_opening_m() > 0.15);  // held against its spring
  CHECK(w.arm(0).aperture_mm > 12);

  // The right arm puts the cube in the drawer; it counts once it rests inside, let go.
  const Eigen::Vector3d cube = w.object_position("cube");
  move_arm(w, 1, Eigen::Vector3d(cube.x(), cube.y(), 0.15), -1);
  move_arm(w, 1, Eigen::Vector3d(cube.x(), cube.y(), 0.035), -1);
  grip(w, 1, 1, 12);
  CHECK(w.object_held("cube", 1));
  CHECK_FALSE(w.object_held("cube", 0));
  const Eigen::Vector3d spot((w.handle_position().x() + 0.036 + 0.77) / 2, w.handle_position().y(), 0.0);
  move_arm(w, 1, Eigen::Vector3d(cube.x(), cube.y(), 0.2), 1);
  move_arm(w, 1, Eigen::Vector3d(spot.x(), spot.y(), 0.2), 1, 120);
  move_arm(w, 1, Eigen::Vector3d(spot.x(), spot.y(), 0.095), 1);
  CHECK_FALSE(TabletopOracle(w).task_succeeded());  // still held
  grip(w, 1, -1, 15);
  move_arm(w, 1, Eigen::Vector3d(spot.x(), spot.y(), 0.2), -1);
  hold_arms(w, 10);
  CHECK(TabletopOracle(w).task_succeeded());

  // Let go of the handle: the spring shuts the drawer, with the cube inside.
  grip(w, 0, -1, 10);
  move_arm(w, 0, w.arm(0).ee_pose.translation() + Eigen::Vector3d(0, 0, 0.1), -1);
  hold_arms(w, 40);
  CHECK(w.drawer_opening_m() < 0.04);
  CHECK(TabletopOracle(w).task_succeeded());
}

TEST_CASE(
    "the bimanual world through the env: 14-column chunks, a telemetry row and events per arm, and "
    "move_both_arms executed with its caps",
    "[sim][bimanual]") {
  auto world = make("PutCubeInDrawer");
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(1);
  TabletopEnv<VirtualClock> env(*world, clock, pool, EnvOptions{false, true});

  // A 7-column chunk is refused on two arms; a 14-column one closes the right gripper only.
  ActionChunk narrow{Eigen::MatrixXd::Zero(16, 7), 16};
  auto refused = run_to_completion(clock, env.execute(narrow));
  REQUIRE(refused);
  REQUIRE_FALSE(*refused);
  CHECK_THAT(refused->error().message, Catch::Contains("14-D"));
  ActionChunk chunk{Eigen::MatrixXd::Zero(16, 14), 16};
  chunk.actions.col(6).setConstant(-1);
  chunk.actions.col(13).setConstant(1);
  chunk.actions.col(0).setConstant(0.2);  // arm 0 moves +x 1 cm per step
  auto record = run_to_completion(clock, env.execute(chunk));
  REQUIRE(record);
  REQUIRE(*record);
  const ChunkRecord& r = **record;
  REQUIRE(r.arms.size() == 2);
  REQUIRE(r.start_pose.size() == 2);
  REQUIRE(r.end_pose.size() == 2);
  CHECK(r.arms[0].achieved_travel_m > 0.12);
  CHECK(r.arms[1].achieved_travel_m < 0.005);
  CHECK(r.arms[1].gripper_command > 0);
  REQUIRE(r.gripper_events.size() == 1);  // the right gripper closed (on nothing)
  CHECK(r.gripper_events[0].arm == 1);
  CHECK(r.gripper_events[0].kind == GripperEventKind::closed);
  CHECK(r.gripper_events[0].aperture_mm < 12);

  // move_both_arms: both arms in the same control steps; the left arm's 10 cm clipped to the 5 cm cap.
  PrimitiveExecutor<TabletopEnv<VirtualClock>> executor(env, executor_limits(world->task()));
  WorldRepairContextDouble repair;
  repair.chunks.push_back(std::make_shared<const ChunkRecord>(r));  // the gripper commands the repair starts from
  const Eigen::Vector3d left = world->arm(0).ee_pose.translation(), right = world->arm(1).ee_pose.translation();
  Segment both;
  both.steps.push_back(Step{
      MoveBothArms{ArmMotion{MoveBy{Eigen::Vector3d(0, 0.10, 0)}}, ArmMotion{MoveBy{Eigen::Vector3d(0, 0, 0.03)}}}});
  auto report = run_to_completion(clock, executor.execute(both, repair));
  REQUIRE(report);
  REQUIRE(*report);
  CHECK((*report)->stop == StopReason::target_clipped);
  const Eigen::Vector3d left_moved = world->arm(0).ee_pose.translation() - left;
  const Eigen::Vector3d right_moved = world->arm(1).ee_pose.translation() - right;
  CHECK(left_moved.y() > 0.035);
  CHECK(left_moved.y() < 0.052);  // the cap, not the 10 cm asked
  CHECK(right_moved.z() > 0.018);
  CHECK(right_moved.z() < 0.032);
  CHECK(world->gripper_command(1) > 0);  // the right hand kept its closed command while it moved
  CHECK(repair.counted == world->steps() - 16);

  // A target outside the workspace for either arm: refused before any motion.
  const auto steps_before = world->steps();
  Segment outside;
  outside.steps.push_back(
      Step{MoveBothArms{ArmMotion{MoveBy{Eigen::Vector3d(0, 0, 0.02)}}, ArmMotion{Eigen::Vector3d(0.5, -0.9, 0.2)}}});
  auto refusal = run_to_completion(clock, executor.execute(outside, repair));
  REQUIRE(refusal);
  REQUIRE(*refusal);
  CHECK((*refusal)->stop == StopReason::refused);
  CHECK(world->steps() == steps_before);
}
