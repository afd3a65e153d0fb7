#pragma once
// The embedded tabletop world (MuJoCo 2.2, offscreen rendering with OSMesa): a table, a plate, a bowl, three
// graspable objects (a green sphere "lime", a red cube, a blue cylinder "can") and a drawer with a handle; a
// Cartesian arm with a parallel two-finger gripper that grasps by friction (two arms on a bimanual task: arm 0 the
// left, arm 1 the right, as in RoboTwin's action layout). Delta end-effector actions at 20 Hz in the robosuite
// convention, 7 columns per arm: [dx, dy, dz] x 5 cm, [rx, ry, rz] x 0.5 rad (yaw only), gripper -1 open / +1 close.
//
// This class is synchronous and not thread-safe; one thread uses it at a time (rendering binds a GL context
// to the calling thread). The privileged accessors (object poses, the success predicate) exist for the
// oracle and the scripted policy; the supervisor never gets this type.
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/arm_state.hpp"
#include "spotter/core/camera.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"
#include "spotter/core/names.hpp"

namespace spotter::sim {

enum class TaskKind { pick_place, open_drawer, close_drawer };
}  // namespace spotter::sim
template <>
struct spotter::enum_names<spotter::sim::TaskKind> {
  static constexpr std::array<std::string_view, 3> names{"pick_place", "open_drawer", "close_drawer"};
};
static_assert(spotter::names_every_enumerator(spotter::sim::TaskKind::close_drawer));
namespace spotter::sim {

struct TaskSpec {
  std::string id;           // e.g. "PickLimeToPlate"
  std::string instruction;  // what the policy is told
  TaskKind kind = TaskKind::pick_place;
  std::string object;        // "lime", "cube", "can" (pick and place)
  bool from_bowl = false;    // the object starts in the bowl
  int official_steps = 300;  // the task's step limit at 1.0x
  int arms = 1;              // 2: bimanual (the left arm holds the drawer open, the right one puts the object in it)
};

/// The built-in tasks: four pick-and-place, two mechanisms, one bimanual (a spring closes its drawer unless held).
const std::vector<TaskSpec>& builtin_tasks();
result<TaskSpec> find_task(std::string_view id);

/// The environment seed of one episode: 256 * (seed + episode).
constexpr std::uint64_t environment_seed(std::uint64_t seed, std::uint64_t episode) { return 256 * (seed + episode); }

struct WorldOptions {
  int image_px = 128;  // square camera images (128 or 256)
  bool render = true;  // false: physics only (no GL), for fast tests
};

struct RenderedView {
  Image rgb;         // row 0 at the top
  DepthImage depth;  // linear depth [m], row 0 at the top
};

class TabletopWorld {
 public:
  static constexpr double control_rate_hz = 20.0;
  static constexpr double translation_scale_m = 0.05;  // per unit action per step
  static constexpr double rotation_scale_rad = 0.5;
  static constexpr const char* cameras[] = {"left", "right", "wrist"};  // of every task (arm 0's wrist)

  /// Builds the scene of a task for an environment seed (object poses and small appearance changes).
  static result<std::unique_ptr<TabletopWorld>> create(const TaskSpec& task, std::uint64_t env_seed,
                                                       const WorldOptions& options = {});
  ~TabletopWorld();
  TabletopWorld(const TabletopWorld&) = delete;
  TabletopWorld& operator=(const TabletopWorld&) = delete;

  /// One 20 Hz control step of a 7-D action [dx, dy, dz, rx, ry, rz, gripper] for arm 0, each clipped to
  /// [-1, 1]; another arm holds its pose and its gripper command.
  void step(const Eigen::Matrix<double, 7, 1>& action);
  /// One step of all arms: 7 columns per arm (arm 0 first); an arm whose columns are missing holds still.
  void step_arms(const Eigen::VectorXd& action);
  std::int64_t steps() const noexcept;
  /// Called after every step, on the stepping thread (e.g. to film the episode); empty: none.
  void on_step(std::function<void()> after_each_step);

  int arm_count() const noexcept;
  ArmState arm(int index = 0) const;  // end effector = the point between the fingertips
  double gripper_command(int index = 0) const noexcept;
  /// The cameras: left, right, and each arm's wrist camera ("wrist", then "wrist1" on a bimanual task).
  std::vector<std::string> camera_names() const;
  /// Renders one camera ("left", "right", "wrist", "wrist1").
  result<RenderedView> render(std::string_view camera);
  result<CameraModel> camera_model(std::string_view camera) const;

  // --- privileged: the oracle and the scripted policy only ---
  const TaskSpec& task() const noexcept;
  Eigen::Vector3d object_position(std::string_view name) const;  // "lime", "cube", "can"
  Eigen::Vector3d plate_position() const;
  Eigen::Vector3d handle_position() const;
  double drawer_opening_m() const;  // 0 closed ... 0.2 fully open
  bool object_held(std::string_view name, int arm = 0) const;
  /// Pick and place: the object rests on the plate and the gripper has let go. Drawer: opened past 0.12 m
  /// (open task) or closed below 0.02 m (close task). Bimanual: the object rests inside the drawer, let go.
  bool task_succeeded() const;

  /// Whole-state snapshot and restore (learning and experiments only; the method never resets the scene).
  std::vector<double> snapshot() const;
  void restore(const std::vector<double>& state);

 private:
  struct Impl;
  explicit TabletopWorld(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// The success predicate as a separate type, held by the evaluation harness only.
class TabletopOracle {
 public:
  explicit TabletopOracle(const TabletopWorld& world) : world_(world) {}
  bool task_succeeded() const { return world_.task_succeeded(); }

 private:
  const TabletopWorld& world_;
};

}  // namespace spotter::sim
