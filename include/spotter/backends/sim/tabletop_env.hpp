#pragma once
// The tabletop world as a spotter Environment (with CartesianControl, DepthSensing, Holds). Physics and rendering
// run on a single-thread pool (the GL context stays on one thread) and are awaited, so supervision overlaps
// execution; a chunk then lasts its steps / 20 Hz on the episode's clock. A cancellation while a chunk (or a
// servo step) is paced keeps its record: the physics has run. hold() servo-holds the arms.
#include <fmt/format.h>

#include <algorithm>
#include <asio/system_error.hpp>
#include <asio/thread_pool.hpp>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/concepts.hpp"
#include "spotter/core/chunk_recorder.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/primitives/back_projection.hpp"
#include "spotter/primitives/executor.hpp"
#include "spotter/rules/screening_rules.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/offload.hpp"

namespace spotter::sim {

/// The repair executor's limits on this world for a task: the box the arm may reach [m] and the task's
/// empty-grasp threshold.
inline ExecutorLimits executor_limits(const TaskSpec& task) {
  ExecutorLimits limits;
  limits.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(0.15, -0.45, 0.005), Eigen::Vector3d(0.95, 0.5, 0.5));
  limits.empty_grasp_mm = rules::empty_grasp_threshold_mm(rules::ScreeningRules{}, task.id);
  return limits;
}

/// The table area where this world's tasks happen [m]: what a camera for a VLM is framed on (like robosuite's
/// agentview cameras), not something the supervisor perceives.
inline Eigen::AlignedBox3d manipulation_region() {
  return Eigen::AlignedBox3d(Eigen::Vector3d(0.3, -0.28, 0.0), Eigen::Vector3d(0.72, 0.26, 0.08));
}

/// The montage a VLM reads on this world: labelled tiles with separators, at most 4 columns (a window of W = 2
/// chunks); the left and right cameras cropped to a square around the manipulation region (the whole image
/// when the region fills it, as it does since the cameras are framed on the table; the wrist camera whole).
/// 528 px tiles make every object >= 24 px across (measured in tests/sim/tabletop_world_test.cpp: 25-46 px).
/// `cameras` is the world, or anything with its camera_model(name) (a RemoteEnv).
template <class Cameras>
MontageLayout vlm_montage_layout(Cameras& cameras, int tile_px = 528) {
  MontageLayout layout;
  layout.max_columns = 4;
  layout.tile_width = layout.tile_height = tile_px;
  layout.label_px = 34;
  layout.separator_px = 3;
  const Eigen::AlignedBox3d region = manipulation_region();
  for (const auto& camera : layout.cameras) {
    auto model = cameras.camera_model(camera);
    CropBox crop;
    if (model && camera != "wrist") {
      double r0 = 1e9, r1 = -1e9, c0 = 1e9, c1 = -1e9;
      for (int corner = 0; corner < 8; ++corner)
        if (auto p = project(*model, region.corner(static_cast<Eigen::AlignedBox3d::CornerType>(corner)))) {
          r0 = std::min(r0, p->row), r1 = std::max(r1, p->row), c0 = std::min(c0, p->col), c1 = std::max(c1, p->col);
        }
      const double side = std::max(r1 - r0, c1 - c0) * 1.05, w = model->width, h = model->height;
      if (side > 0 && side < std::min(w, h)) {  // a square around the region's centre, kept inside the image
        const double cx = std::clamp((c0 + c1) / 2, side / 2, w - side / 2);
        const double cy = std::clamp((r0 + r1) / 2, side / 2, h - side / 2);
        crop = CropBox{(cx - side / 2) / w, (cy - side / 2) / h, (cx + side / 2) / w, (cy + side / 2) / h};
      }
    }
    layout.crops.push_back(crop);
  }
  return layout;
}

/// The embedded world's action convention.
inline ActionScales action_scales() {
  return ActionScales{TabletopWorld::translation_scale_m, TabletopWorld::rotation_scale_rad, 8};
}

struct EnvOptions {
  bool record_frames = true;    // render 3 cameras at the middle and at the end of every chunk
  bool pace_robot_time = true;  // sleep steps / 20 Hz on the clock after each chunk (and each servo step)
};

template <class C>
class TabletopEnv {
 public:
  TabletopEnv(TabletopWorld& world, C& clock, asio::thread_pool& pool, EnvOptions options = {})
      : world_(world), clock_(clock), pool_(pool), options_(options) {}

  /// The state now, with the three cameras' images when frames are recorded (the judge's fresh look after a
  /// repair segment).
  task<result<Observation>> observe() {
    co_return co_await offload(pool_, clock_, [&] {
      Observation o;
      o.step = world_.steps();
      o.arms = arms();
      if (options_.record_frames) o.images = render_cameras();
      return o;
    });
  }

  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    if (chunk.actions.cols() < 7 * world_.arm_count())
      co_return fail(errc::invalid_input, fmt::format("this task's actions are {}-D (7 per arm), the chunk's {}-D",
                                                      7 * world_.arm_count(), chunk.actions.cols()));
    auto record = co_await offload(pool_, clock_, [&] { return run_chunk(chunk); });
    if (options_.pace_robot_time) co_await paced(steps_to_duration(record.steps(), TabletopWorld::control_rate_hz));
    co_return record;
  }

  /// Servo-holds every arm at its commanded pose with its gripper command kept: one control step of the command
  /// servo() gives an arm it leaves out. What run_episode() asks when the episode is cancelled.
  task<result<void>> hold() {
    ++holds_;
    auto held = co_await servo(ServoCommand{});
    if (!held) co_return unexpected{held.error()};
    co_return ok();
  }
  int holds() const noexcept { return holds_; }

  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    // An arm the command leaves out holds its pose and its gripper command.
    Eigen::VectorXd action = Eigen::VectorXd::Zero(7 * world_.arm_count());
    for (int a = 0; a < world_.arm_count(); ++a) action[7 * a + 6] = world_.gripper_command(a);
    for (const auto& arm : command.arms) {
      if (arm.arm < 0 || arm.arm >= world_.arm_count()) continue;
      action.segment<3>(7 * arm.arm) = arm.delta_position_m / TabletopWorld::translation_scale_m;
      action[7 * arm.arm + 5] = arm.delta_rotation_rad.z() / TabletopWorld::rotation_scale_rad;
      action[7 * arm.arm + 6] = arm.gripper;
    }
    auto state = co_await offload(pool_, clock_, [&] {
      world_.step_arms(action);
      return arms();
    });
    if (options_.pace_robot_time) co_await paced(steps_to_duration(1, TabletopWorld::control_rate_hz));
    co_return state;
  }

  task<result<DepthImage>> depth(std::string_view camera) {
    const std::string name(camera);
    auto view = co_await offload(pool_, clock_, [&] { return world_.render(name); });
    if (!view) co_return unexpected{view.error()};
    co_return view->depth;
  }
  result<CameraModel> camera_model(std::string_view camera) { return world_.camera_model(camera); }

 private:
  // Robot time after physics that has run: a cancellation cuts the wait, not the motion (which has happened).
  task<void> paced(duration d) {
    try {
      co_await clock_.sleep_for(d);
    } catch (const asio::system_error&) {
    }
  }

  std::vector<ArmState> arms() const {
    std::vector<ArmState> states;
    for (int a = 0; a < world_.arm_count(); ++a) states.push_back(world_.arm(a));
    return states;
  }
  std::vector<double> gripper_commands() const {
    std::vector<double> commands;
    for (int a = 0; a < world_.arm_count(); ++a) commands.push_back(world_.gripper_command(a));
    return commands;
  }

  // Every camera's RGB now (three; four with two arms) (on the pool thread, which holds the GL context).
  std::vector<NamedImage> render_cameras() {
    std::vector<NamedImage> images;
    for (const std::string& camera : world_.camera_names())
      if (auto view = world_.render(camera)) images.push_back(NamedImage{camera, view->rgb});
    return images;
  }

  // Runs on the pool thread.
  ChunkRecord run_chunk(const ActionChunk& chunk) {
    ChunkRecorder recorder(arms(), gripper_commands(), world_.steps(), action_scales());
    const std::vector<int> frames = ChunkRecorder::frame_steps(chunk.execute_steps);
    const Eigen::Index columns = 7 * world_.arm_count();
    for (int i = 0; i < chunk.execute_steps; ++i) {
      const Eigen::VectorXd a = chunk.actions.row(i).head(columns).transpose();
      world_.step_arms(a);
      recorder.stepped(a, arms(), gripper_commands(), world_.steps());
      if (options_.record_frames && frames.size() > 1 && i + 1 == frames.front()) recorder.add_frame(frame_now());
    }
    if (options_.record_frames) recorder.add_frame(frame_now());
    return std::move(recorder).finish(arms(), gripper_commands(), world_.steps());
  }

  Frame frame_now() {
    Frame frame;
    frame.step = world_.steps();
    frame.images = render_cameras();
    return frame;
  }

  TabletopWorld& world_;
  C& clock_;
  asio::thread_pool& pool_;
  EnvOptions options_;
  int holds_ = 0;
};

static_assert(CartesianControl<TabletopEnv<VirtualClock>> && DepthSensing<TabletopEnv<VirtualClock>> &&
              Holds<TabletopEnv<VirtualClock>>);
static_assert(RepairExecutor<PrimitiveExecutor<TabletopEnv<VirtualClock>>>);

}  // namespace spotter::sim
