#pragma once
// A scripted stand-in for a VLA on the tabletop world, chunked like Cosmos Policy (plans 32 steps, executes 16)
// or pi0.5 (50 / 25). It reads simulator state (it is the policy, not the supervisor), adds seeded noise, and
// fails the way real policies do: a missed grasp (lateral offset 3.5-12 cm), a premature release in transport,
// the wrong object, a missed drawer handle. After a failure it replays the shape of a successful trajectory
// (carries nothing to the plate) and recovers only by chance; when a repair has put the object in its hand,
// it carries on from there.
#include <Eigen/Core>
#include <cmath>
#include <functional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/concepts.hpp"

namespace spotter::sim {

struct FailureRates {
  double missed_grasp = 0.30;
  double premature_release = 0.06;
  double wrong_object = 0.04;
  double retry_by_chance = 0.25;  // after a failed grasp, chance that it tries again properly
};

class ScriptedTabletopPolicy {
 public:
  /// Where it reads the simulator's state at each chunk boundary: the in-process world, or a simulator
  /// service's oracle port (the stand-in is privileged; a real VLA reads only the observation).
  using TruthSource = std::function<task<result<TabletopTruth>>()>;

  /// The in-process world's state, read on the caller's thread.
  static TruthSource in_process(const TabletopWorld& world) {
    return [&world]() -> task<result<TabletopTruth>> { co_return truth_of(world); };
  }

  /// Reads the in-process world.
  ScriptedTabletopPolicy(const TabletopWorld& world, std::uint64_t seed, int horizon_steps = 32, int execute_steps = 16,
                         FailureRates rates = {})
      : ScriptedTabletopPolicy(world.task(), in_process(world), seed, horizon_steps, execute_steps, rates) {}

  ScriptedTabletopPolicy(TaskSpec task, TruthSource truth, std::uint64_t seed, int horizon_steps = 32,
                         int execute_steps = 16, FailureRates rates = {})
      : task_(std::move(task)),
        truth_(std::move(truth)),
        rng_(seed),
        horizon_(horizon_steps),
        execute_(execute_steps),
        rates_(rates) {
    std::uniform_real_distribution<double> u(0, 1);
    const double draw = u(rng_);
    if (draw < rates_.missed_grasp)
      failure_ = Failure::missed_grasp;
    else if (draw < rates_.missed_grasp + rates_.premature_release)
      failure_ = Failure::premature_release;
    else if (draw < rates_.missed_grasp + rates_.premature_release + rates_.wrong_object)
      failure_ = Failure::wrong_object;
    const double angle = std::uniform_real_distribution<double>(0, 2 * M_PI)(rng_);
    const double distance = std::uniform_real_distribution<double>(0.035, 0.12)(rng_);
    miss_offset_ = Eigen::Vector3d(distance * std::cos(angle), distance * std::sin(angle), 0);
  }

  enum class Failure { none, missed_grasp, premature_release, wrong_object };
  Failure failure() const noexcept { return failure_; }

  task<result<ActionChunk>> infer(const Observation&, std::string_view) {
    result<TabletopTruth> truth = co_await truth_();
    if (!truth) co_return unexpected{truth.error_value()};
    ActionChunk chunk;
    chunk.actions = Eigen::MatrixXd::Zero(horizon_, 7);
    chunk.execute_steps = execute_;
    const Plan plan = plan_chunk(*truth);
    // Follow the plan's waypoints open-loop, as a chunked policy does, with a little seeded noise.
    Eigen::Vector3d ee = truth->arm.ee_pose.translation();
    std::normal_distribution<double> noise(0, 0.02);
    std::size_t next = 0;
    for (int i = 0; i < horizon_; ++i) {
      while (next + 1 < plan.waypoints.size() && (plan.waypoints[next] - ee).norm() < 0.008) ++next;
      const bool at_last = next + 1 == plan.waypoints.size() && (plan.waypoints[next] - ee).norm() < 0.008;
      Eigen::Vector3d step = Eigen::Vector3d::Zero();
      if (!plan.waypoints.empty())
        step = ((plan.waypoints[next] - ee) / TabletopWorld::translation_scale_m).cwiseMax(-0.45).cwiseMin(0.45);
      for (int k = 0; k < 3; ++k) chunk.actions(i, k) = step[k] + noise(rng_);
      ee += step * TabletopWorld::translation_scale_m * 0.9;  // what it expects to move
      chunk.actions(i, 6) = (at_last || plan.waypoints.empty()) ? plan.gripper_at_end : plan.gripper_on_the_way;
    }
    co_return chunk;
  }

 private:
  struct Plan {
    std::vector<Eigen::Vector3d> waypoints;
    double gripper_on_the_way = -1.0;  // -1 open, +1 closed
    double gripper_at_end = -1.0;
  };
  static double grasp_height(std::string_view object) { return object == "can" ? 0.045 : 0.035; }

  std::string target_object() const {
    const auto& task = task_;
    if (failure_ != Failure::wrong_object) return task.object;
    return task.object == "lime" ? "cube" : "lime";
  }

  // Decided once per chunk from the state now (privileged) and the policy's own progress.
  Plan plan_chunk(const TabletopTruth& world) {
    const auto& task = task_;
    if (task.kind != TaskKind::pick_place) return drawer_plan(world);
    const std::string object = target_object();
    const Eigen::Vector3d ee = world.arm.ee_pose.translation();
    const Eigen::Vector3d plate = world.plate;
    const bool closed = world.gripper_command > 0;
    const Eigen::Vector3d over_plate(plate.x(), plate.y(), 0.15), place(plate.x(), plate.y(), 0.075);
    if (closed && world.holds(object)) {  // carry, lower, release
      attempted_ = true;
      if (failure_ == Failure::premature_release && !released_ && ++carried_chunks_ >= 2) {
        released_ = true;  // it lets go once, in transport
        return {{ee}, -1.0, -1.0};
      }
      return {{Eigen::Vector3d(ee.x(), ee.y(), std::max(ee.z(), 0.15)), over_plate, place}, 1.0, -1.0};
    }
    if (closed && world.arm.aperture_mm > 15) return {{ee}, 1.0, 1.0};  // the fingers are still settling
    if (closed) {  // closed on nothing: the shape of success goes on, with nothing in the hand
      if (!replayed_) {
        replayed_ = true;
        return {{Eigen::Vector3d(ee.x(), ee.y(), 0.15), over_plate, place}, 1.0, -1.0};
      }
      return {{Eigen::Vector3d(ee.x(), ee.y(), std::max(ee.z(), 0.15))}, -1.0, -1.0};
    }
    const Eigen::Vector3d at = world.object(object);
    if ((at.head<2>() - plate.head<2>()).norm() < 0.06) return {{Eigen::Vector3d(ee.x(), ee.y(), 0.2)}, -1.0, -1.0};
    if (attempted_ && !retrying_) {
      // It recovers only by chance: one draw per failed attempt, not one per chunk.
      if (!retry_drawn_) {
        retry_drawn_ = true;
        retrying_ = std::uniform_real_distribution<double>(0, 1)(rng_) < rates_.retry_by_chance;
      }
      if (!retrying_) return {{Eigen::Vector3d(ee.x(), ee.y(), std::max(ee.z(), 0.15))}, -1.0, -1.0};
    }
    const Eigen::Vector3d offset =
        (failure_ == Failure::missed_grasp && !retrying_) ? miss_offset_ : Eigen::Vector3d::Zero();
    const Eigen::Vector3d spot = at + offset;
    const double z = grasp_height(object);
    attempted_ = attempted_ || (ee - Eigen::Vector3d(spot.x(), spot.y(), z)).norm() < 0.03;
    return {{Eigen::Vector3d(spot.x(), spot.y(), std::max(0.14, ee.z() > 0.1 ? 0.14 : ee.z())),
             Eigen::Vector3d(spot.x(), spot.y(), z)},
            -1.0,
            1.0};
  }

  Plan drawer_plan(const TabletopTruth& world) {
    const bool open_task = task_.kind == TaskKind::open_drawer;
    const Eigen::Vector3d ee = world.arm.ee_pose.translation();
    const Eigen::Vector3d handle = world.handle;
    const Eigen::Vector3d offset = failure_ == Failure::missed_grasp
                                       ? Eigen::Vector3d(0, miss_offset_.y() > 0 ? 0.07 : -0.07, 0)
                                       : Eigen::Vector3d::Zero();
    if (open_task) {
      const Eigen::Vector3d grip_at = handle + offset + Eigen::Vector3d(0, 0, 0.005);
      if (world.gripper_command > 0)  // pull
        return {{Eigen::Vector3d(ee.x() - 0.08, ee.y(), ee.z())}, 1.0, 1.0};
      return {{Eigen::Vector3d(grip_at.x(), grip_at.y(), 0.15), grip_at}, -1.0, 1.0};
    }
    const Eigen::Vector3d push_from = handle + offset + Eigen::Vector3d(-0.04, 0, 0);
    if ((ee - push_from).norm() < 0.02 || pushing_) {
      pushing_ = true;
      return {{Eigen::Vector3d(ee.x() + 0.1, push_from.y(), push_from.z())}, -1.0, -1.0};
    }
    return {{Eigen::Vector3d(push_from.x(), push_from.y(), 0.15), push_from}, -1.0, -1.0};
  }

  TaskSpec task_;
  TruthSource truth_;
  std::mt19937_64 rng_;
  int horizon_;
  int execute_;
  FailureRates rates_;
  Failure failure_ = Failure::none;
  Eigen::Vector3d miss_offset_ = Eigen::Vector3d::Zero();
  bool attempted_ = false;  // it has been at the object with the gripper open
  bool replayed_ = false;   // the empty-handed carry after a miss is done
  bool retrying_ = false;
  bool retry_drawn_ = false;
  int carried_chunks_ = 0;
  bool released_ = false;
  bool pushing_ = false;
};

}  // namespace spotter::sim
template <>
struct spotter::enum_names<spotter::sim::ScriptedTabletopPolicy::Failure> {
  static constexpr std::array<std::string_view, 4> names{"none", "missed_grasp", "premature_release", "wrong_object"};
};
static_assert(spotter::names_every_enumerator(spotter::sim::ScriptedTabletopPolicy::Failure::wrong_object));
namespace spotter::sim {
static_assert(Policy<ScriptedTabletopPolicy>);

}  // namespace spotter::sim
