#pragma once
// The primitive executor: runs one plan segment on an environment with Cartesian control, one control step at
// a time, with caps, a workspace box and the stop conditions of the reference executor (METHOD.md):
//   closed on nothing, overshoot, target clipped, servo did not reach, contact force, budget, checkpoint,
// reported in that order when several hold; the episode's end is checked after every control step and wins.
// It models RepairExecutor.
#include <fmt/format.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "spotter/concepts.hpp"
#include "spotter/core/plan.hpp"
#include "spotter/primitives/back_projection.hpp"

namespace spotter {

struct ExecutorLimits {
  double max_translation_m = 0.05;      // per move step ...
  double relaxed_translation_m = 0.60;  // ... unless the target is near a recorded waypoint or grasp event
  double relax_radius_m = 0.08;
  double max_rotation_rad = 0.35;    // per rotate step
  double servo_tolerance_m = 0.012;  // a move reached its target when this close
  double servo_step_m = 0.01;        // largest commanded translation per control step [m]
  double rotation_step_rad = 0.05;   // largest commanded rotation per control step [rad]
  int servo_slack_steps = 10;        // steps allowed beyond distance / servo_step before "did not reach"
  int gripper_steps = 10;            // control steps to open or close
  int max_act_chunks_per_step = 2;
  int max_act_chunks_per_intervention = 4;
  double max_contact_force_n = 40.0;
  double empty_grasp_mm = default_empty_grasp_mm;  // closing below this is "closed on nothing" (4 mm on mug tasks)
  double pregrasp_open_mm = 30.0;         // the pre-grasp anchor is a pose with the gripper open wider than this
  std::int64_t pregrasp_lead_steps = 16;  // ... at least this many steps before the empty closure
  Eigen::AlignedBox3d workspace{Eigen::Vector3d(-1, -1, 0), Eigen::Vector3d(1, 1, 2)};  // targets outside refused [m]
  ImageOrigin image_origin = ImageOrigin::top_left;  // of pixel targets (DepthImage rows are always top-down)
};

/// The pre-grasp anchor of an arm: the start pose of the last chunk that began at least `lead` steps before
/// the latest empty closure and whose gripper was open wider than `open_mm` at its start.
inline std::optional<Eigen::Isometry3d> pregrasp_anchor(std::span<const ChunkPtr> history, int arm, double empty_mm,
                                                        double open_mm, std::int64_t lead_steps) {
  std::optional<std::int64_t> closure_step;
  for (const auto& chunk : history)
    for (const auto& e : chunk->gripper_events)
      if (e.arm == arm && e.kind == GripperEventKind::closed && e.aperture_mm < empty_mm) closure_step = e.step;
  if (!closure_step) return std::nullopt;
  std::optional<Eigen::Isometry3d> anchor;
  for (const auto& chunk : history) {
    const auto a = static_cast<std::size_t>(arm);
    if (chunk->first_step > *closure_step - lead_steps) break;
    if (a < chunk->arms.size() && a < chunk->start_pose.size() && chunk->arms[a].aperture_start_mm > open_mm)
      anchor = chunk->start_pose[a];
  }
  return anchor;
}

template <class E>
class PrimitiveExecutor {
  static_assert(CartesianControl<E>,
                "spotter: the primitive executor needs an environment with servo() "
                "(spotter::CartesianControl)");

 public:
  PrimitiveExecutor(E& env, ExecutorLimits limits = {}) : env_(env), limits_(limits) {}

  const ExecutorLimits& limits() const noexcept { return limits_; }

  task<result<SegmentReport>> execute(const Segment& segment, RepairContext& context) {
    SegmentReport report;
    auto observation = co_await env_.observe();
    if (!observation) co_return unexpected{observation.error()};
    arms_ = observation->arms;
    if (arms_.empty()) co_return fail(errc::invalid_input, "the environment reports no arm state");
    // The gripper commands carry over from one segment to the next: a hand the last segment opened stays open.
    if (context.intervention_index() != intervention_ || gripper_.size() != arms_.size()) {
      intervention_ = context.intervention_index();
      act_chunks_used_ = 0;
      visited_.clear();
      init_gripper_commands(context);
    }

    int number = 0;
    for (const Step& step : segment.steps) {
      ++number;
      Run run;
      run.entry.step = number;
      run.entry.op = std::string(op_name(step.op));
      run.entry.arm = step.arm;
      if (step.arm < 0 || static_cast<std::size_t>(step.arm) >= arms_.size()) {
        refuse(report, fmt::format("step {} ({}): arm {} does not exist", number, run.entry.op, step.arm));
        co_return report;
      }
      run.entry.before_m = position(step.arm);
      if (std::holds_alternative<HandBack>(step.op)) {
        report.stop = StopReason::hand_back;
        co_return report;
      }
      auto done = co_await run_step(step, context, run, report);
      if (!done) co_return unexpected{done.error()};
      if (!run.refusal.empty()) {
        refuse(report, fmt::format("step {} ({}): {}", number, run.entry.op, run.refusal));
        co_return report;
      }
      run.entry.after_m = position(step.arm);
      run.entry.aperture_mm = arms_[static_cast<std::size_t>(step.arm)].aperture_mm;
      report.control_steps += run.entry.control_steps;
      ++report.primitives_executed;
      const auto stop = stop_reason(run);
      report.log.push_back(render(run.entry));
      report.steps.push_back(std::move(run.entry));
      if (stop) {
        report.stop = *stop;
        report.stop_detail = fmt::format("at step {}", number);
        co_return report;
      }
      if (step.checkpoint) {
        report.stop = StopReason::checkpoint;
        co_return report;
      }
    }
    co_return report;
  }

 private:
  struct Run {
    ExecutedStep entry;
    bool closed_on_nothing = false, overshoot = false, clipped = false, servo_missed = false, force = false,
         budget = false, episode_done = false;
    std::string refusal;  // non-empty: the step was refused before it moved
  };

  static std::optional<StopReason> stop_reason(Run& run) {
    auto flag = [&](bool on, const char* name) {
      if (on) run.entry.flags.emplace_back(name);
    };
    flag(run.closed_on_nothing, "closed_on_nothing");
    flag(run.overshoot, "overshoot");
    flag(run.clipped, "clipped");
    flag(run.servo_missed, "servo_missed");
    flag(run.force, "contact_force");
    flag(run.budget, "budget");
    if (run.episode_done) return StopReason::episode_done;
    if (run.closed_on_nothing) return StopReason::closed_on_nothing;
    if (run.overshoot) return StopReason::overshoot;
    if (run.clipped) return StopReason::target_clipped;
    if (run.servo_missed) return StopReason::servo_missed;
    if (run.force) return StopReason::contact_force;
    if (run.budget) return StopReason::budget;
    return std::nullopt;
  }

  static void refuse(SegmentReport& report, std::string why) {
    report.stop = StopReason::refused;
    report.stop_detail = why;
    report.log.push_back("refused: " + std::move(why));
  }

  static std::string render(const ExecutedStep& e) {
    std::string line =
        fmt::format("{} {} arm {}: ({:.3f}, {:.3f}, {:.3f}) -> ({:.3f}, {:.3f}, {:.3f}) m", e.step, e.op, e.arm,
                    e.before_m.x(), e.before_m.y(), e.before_m.z(), e.after_m.x(), e.after_m.y(), e.after_m.z());
    line += fmt::format(
        ", target ({:.3f}, {:.3f}, {:.3f}), moved {:.3f} m, aperture {:.1f} mm, force {:.1f} N, {} steps",
        e.target_m.x(), e.target_m.y(), e.target_m.z(), e.moved_m, e.aperture_mm, e.max_force_n, e.control_steps);
    for (const auto& f : e.flags) line += " [" + f + "]";
    if (!e.note.empty()) line += "; " + e.note;
    return line;
  }

  Eigen::Vector3d position(int arm) const { return arms_[static_cast<std::size_t>(arm)].ee_pose.translation(); }

  void init_gripper_commands(RepairContext& context) {
    gripper_.assign(arms_.size(), -1.0);
    const auto history = context.history();
    if (!history.empty())
      for (std::size_t a = 0; a < arms_.size() && a < history.back()->arms.size(); ++a)
        gripper_[a] = history.back()->arms[a].gripper_command;
  }

  /// The translation cap for a target: relaxed near a recorded waypoint or grasp event.
  double translation_cap(const Eigen::Vector3d& target, RepairContext& context) const {
    auto near = [&](const Eigen::Vector3d& p) { return (p - target).norm() <= limits_.relax_radius_m; };
    for (const auto& pose : context.takeover_pose())
      if (near(pose.translation())) return limits_.relaxed_translation_m;
    for (const auto& point : visited_)
      if (near(point)) return limits_.relaxed_translation_m;
    for (const auto& chunk : context.history()) {
      for (const auto& pose : chunk->start_pose)
        if (near(pose.translation())) return limits_.relaxed_translation_m;
      for (const auto& pose : chunk->end_pose)
        if (near(pose.translation())) return limits_.relaxed_translation_m;
      for (const auto& event : chunk->gripper_events)
        if (near(event.ee_position_m)) return limits_.relaxed_translation_m;
    }
    return limits_.max_translation_m;
  }

  /// Resolves a target to a world point, or says why it cannot be one.
  task<result<Eigen::Vector3d>> resolve(const std::variant<Eigen::Vector3d, PixelTarget>& target, std::string& note) {
    if (const auto* p = std::get_if<Eigen::Vector3d>(&target)) co_return *p;
    const auto& pixel = std::get<PixelTarget>(target);
    if constexpr (DepthSensing<E>) {
      auto model = env_.camera_model(pixel.camera);
      if (!model) co_return unexpected{model.error()};
      auto depth = co_await env_.depth(pixel.camera);
      if (!depth) co_return unexpected{depth.error()};
      auto point = back_project_pixel(*model, *depth, pixel.row, pixel.col, limits_.image_origin);
      if (!point) co_return fail(errc::invalid_input, fmt::format("{} camera {}", pixel.camera, point.error().message));
      note = fmt::format("pixel ({}, {}) of {} -> ({:.3f}, {:.3f}, {:.3f}) m, dz {:.3f} m", pixel.row, pixel.col,
                         pixel.camera, point->x(), point->y(), point->z(), pixel.dz_m);
      co_return Eigen::Vector3d(*point + Eigen::Vector3d(0, 0, pixel.dz_m));
    } else {
      co_return fail(errc::invalid_input, "this environment has no depth sensing for pixel targets");
    }
  }

  /// One control step; returns false when the run must stop (force, overshoot, budget, episode end).
  task<result<bool>> control_step(ServoCommand command, RepairContext& context, Run& run,
                                  const std::vector<double>& requested_m, std::vector<double>& moved_m) {
    if (context.remaining_steps() <= 0) {
      run.budget = true;
      co_return false;
    }
    auto states = co_await env_.servo(command);
    if (!states) co_return unexpected{states.error()};
    if (states->size() != arms_.size())
      co_return fail(errc::invalid_reply,
                     fmt::format("servo() returned {} arm states for {} arms", states->size(), arms_.size()));
    context.count_steps(1);
    ++run.entry.control_steps;
    bool go_on = true;
    for (std::size_t a = 0; a < arms_.size(); ++a) {
      moved_m[a] += ((*states)[a].ee_pose.translation() - arms_[a].ee_pose.translation()).norm();
      run.entry.max_force_n = std::max(run.entry.max_force_n, (*states)[a].contact_force_n);
      if ((*states)[a].contact_force_n > limits_.max_contact_force_n) run.force = true;
      if (moved_m[a] > std::max(3.0 * requested_m[a], 0.10)) run.overshoot = true;
    }
    arms_ = std::move(*states);
    run.entry.moved_m = *std::max_element(moved_m.begin(), moved_m.end());
    if (run.force || run.overshoot) go_on = false;
    if (context.episode_should_end()) {
      run.episode_done = true;
      go_on = false;
    }
    co_return go_on;
  }

  /// Servos the given arms to their targets together (std::nullopt: that arm holds still).
  task<result<void>> servo_to(const std::vector<std::optional<Eigen::Vector3d>>& targets, RepairContext& context,
                              Run& run) {
    std::vector<double> requested(arms_.size(), 0.0), moved(arms_.size(), 0.0);
    double longest = 0;
    for (std::size_t a = 0; a < arms_.size(); ++a)
      if (targets[a]) {
        requested[a] = (*targets[a] - arms_[a].ee_pose.translation()).norm();
        longest = std::max(longest, requested[a]);
      }
    const int max_steps = static_cast<int>(std::ceil(longest / limits_.servo_step_m)) + limits_.servo_slack_steps;
    for (int k = 0; k < max_steps; ++k) {
      bool reached = true;
      ServoCommand command;
      for (std::size_t a = 0; a < arms_.size(); ++a) {
        ArmCommand arm{static_cast<int>(a), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), gripper_[a]};
        if (targets[a]) {
          Eigen::Vector3d delta = *targets[a] - arms_[a].ee_pose.translation();
          if (delta.norm() > limits_.servo_tolerance_m) reached = false;
          if (delta.norm() > limits_.servo_step_m) delta *= limits_.servo_step_m / delta.norm();
          arm.delta_position_m = delta;
        }
        command.arms.push_back(arm);
      }
      if (reached) break;
      auto go_on = co_await control_step(std::move(command), context, run, requested, moved);
      if (!go_on) co_return unexpected{go_on.error()};
      if (!*go_on) {
        remember_visited();
        co_return ok();
      }
    }
    for (std::size_t a = 0; a < arms_.size(); ++a)
      if (targets[a] && (*targets[a] - arms_[a].ee_pose.translation()).norm() > limits_.servo_tolerance_m)
        run.servo_missed = true;
    remember_visited();
    co_return ok();
  }

  /// Where the arms went during this intervention: visited waypoints, like the recorded ones.
  void remember_visited() {
    for (const auto& arm : arms_) visited_.push_back(arm.ee_pose.translation());
  }

  /// Caps and checks one arm's target; false (with run.refusal set) when it must not be servoed to.
  bool cap_target(int arm, Eigen::Vector3d& target, RepairContext& context, Run& run) const {
    if (!target.allFinite()) {
      run.refusal = "the target is not a finite point";
      return false;
    }
    if (!limits_.workspace.contains(target)) {
      run.refusal =
          fmt::format("target ({:.3f}, {:.3f}, {:.3f}) m is outside the workspace", target.x(), target.y(), target.z());
      return false;
    }
    run.entry.requested_m = target;
    const Eigen::Vector3d from = position(arm);
    const double distance = (target - from).norm();
    const double cap = translation_cap(target, context);
    if (distance > cap) {
      target = from + (target - from) * (cap / distance);
      run.clipped = true;
    }
    run.entry.target_m = target;
    return true;
  }

  task<result<void>> move_arms(const std::vector<std::optional<Eigen::Vector3d>>& wanted, RepairContext& context,
                               Run& run) {
    std::vector<std::optional<Eigen::Vector3d>> targets = wanted;
    for (std::size_t a = 0; a < targets.size(); ++a)
      if (targets[a] && !cap_target(static_cast<int>(a), *targets[a], context, run)) co_return ok();
    co_return co_await servo_to(targets, context, run);
  }

  task<result<void>> move_one(int arm, Eigen::Vector3d target, RepairContext& context, Run& run) {
    std::vector<std::optional<Eigen::Vector3d>> targets(arms_.size());
    targets[static_cast<std::size_t>(arm)] = target;
    co_return co_await move_arms(targets, context, run);
  }

  task<result<void>> set_gripper(int arm, double command, RepairContext& context, Run& run) {
    gripper_[static_cast<std::size_t>(arm)] = command;
    std::vector<double> requested(arms_.size(), 0.0), moved(arms_.size(), 0.0);
    for (int k = 0; k < limits_.gripper_steps; ++k) {
      ServoCommand hold;
      for (std::size_t a = 0; a < arms_.size(); ++a)
        hold.arms.push_back(
            ArmCommand{static_cast<int>(a), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), gripper_[a]});
      auto go_on = co_await control_step(std::move(hold), context, run, requested, moved);
      if (!go_on) co_return unexpected{go_on.error()};
      if (!*go_on) break;
    }
    run.entry.target_m = run.entry.requested_m = position(arm);
    if (command > 0 && arms_[static_cast<std::size_t>(arm)].aperture_mm < limits_.empty_grasp_mm)
      run.closed_on_nothing = true;
    co_return ok();
  }

  task<result<void>> rotate(int arm, double angle_rad, RepairContext& context, Run& run) {
    if (!std::isfinite(angle_rad)) {
      run.refusal = "the rotation angle is not finite";
      co_return ok();
    }
    if (std::abs(angle_rad) > limits_.max_rotation_rad) {
      angle_rad = std::copysign(limits_.max_rotation_rad, angle_rad);
      run.clipped = true;
    }
    run.entry.target_m = run.entry.requested_m = position(arm);
    const int steps = static_cast<int>(std::ceil(std::abs(angle_rad) / limits_.rotation_step_rad));
    std::vector<double> requested(arms_.size(), 0.0), moved(arms_.size(), 0.0);
    for (int k = 0; k < steps; ++k) {
      const double slice = angle_rad / steps;
      const auto a = static_cast<std::size_t>(arm);
      ServoCommand command;
      for (std::size_t i = 0; i < arms_.size(); ++i)
        command.arms.push_back(
            ArmCommand{static_cast<int>(i), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), gripper_[i]});
      command.arms[a].delta_rotation_rad = arms_[a].ee_pose.linear() * Eigen::Vector3d(0, 0, slice);  // approach axis
      auto go_on = co_await control_step(std::move(command), context, run, requested, moved);
      if (!go_on) co_return unexpected{go_on.error()};
      if (!*go_on) break;
    }
    co_return ok();
  }

  task<result<void>> retreat(int arm, const Retreat& r, RepairContext& context, Run& run) {
    const auto a = static_cast<std::size_t>(arm);
    std::optional<Eigen::Vector3d> target;
    if (r.target == RetreatTarget::takeover_pose) {
      if (a < context.takeover_pose().size()) target = context.takeover_pose()[a].translation();
    } else if (r.target == RetreatTarget::pregrasp_anchor) {
      if (auto anchor = pregrasp_anchor(context.history(), arm, limits_.empty_grasp_mm, limits_.pregrasp_open_mm,
                                        limits_.pregrasp_lead_steps))
        target = anchor->translation();
    } else {
      for (const auto& chunk : context.history())
        if (chunk->index == r.chunk && a < chunk->start_pose.size()) target = chunk->start_pose[a].translation();
    }
    if (!target) {
      run.refusal = r.target == RetreatTarget::takeover_pose ? "no takeover pose is recorded"
                    : r.target == RetreatTarget::pregrasp_anchor
                        ? "no pre-grasp anchor is recorded (no empty grasp yet)"
                        : fmt::format("no pose is recorded for chunk {}", r.chunk);
      co_return ok();
    }
    // The arm, not the scene: if the fingers held something when the takeover began, let go first.
    const auto history = context.history();
    if (!history.empty() && a < history.back()->arms.size()) {
      const auto& last = history.back()->arms[a];
      if (last.gripper_command > 0 && last.aperture_mm >= limits_.empty_grasp_mm && gripper_[a] > 0) {
        auto opened = co_await set_gripper(arm, -1.0, context, run);
        if (!opened) co_return opened;
        run.entry.note = "opened the fingers first (they held something at takeover)";
        if (run.episode_done || run.budget || run.force) co_return ok();
      }
    }
    co_return co_await move_one(arm, *target, context, run);
  }

  task<result<void>> act(const Act& a, RepairContext& context, Run& run, SegmentReport& report) {
    const int allowed = std::min(
        {a.chunks, limits_.max_act_chunks_per_step, limits_.max_act_chunks_per_intervention - act_chunks_used_});
    if (allowed <= 0) {
      run.refusal = fmt::format("the act budget of this intervention is spent ({} chunks)",
                                limits_.max_act_chunks_per_intervention);
      co_return ok();
    }
    for (int i = 0; i < allowed; ++i) {
      auto chunk = co_await context.act_chunk();
      if (!chunk) {
        run.budget = true;
        break;
      }
      ++act_chunks_used_;
      run.entry.control_steps += (*chunk)->steps();  // the runtime counted them against T already
      report.act_chunks.push_back(*chunk);
      for (std::size_t a = 0; a < gripper_.size() && a < (*chunk)->arms.size(); ++a)
        gripper_[a] = (*chunk)->arms[a].gripper_command;  // the policy's chunk left the gripper so
      if (context.episode_should_end()) {
        run.episode_done = true;
        break;
      }
    }
    auto observation = co_await env_.observe();
    if (!observation) co_return unexpected{observation.error()};
    arms_ = observation->arms;
    co_return ok();
  }

  task<result<void>> run_step(const Step& step, RepairContext& context, Run& run, SegmentReport& report) {
    const int arm = step.arm;
    if (const auto* move = std::get_if<MoveTo>(&step.op)) {
      auto target = co_await resolve(move->target, run.entry.note);
      if (!target) {
        run.refusal = target.error().message;
        co_return ok();
      }
      co_return co_await move_one(arm, *target, context, run);
    }
    if (const auto* by = std::get_if<MoveBy>(&step.op))
      co_return co_await move_one(arm, position(arm) + by->offset_m, context, run);
    if (const auto* lift = std::get_if<Lift>(&step.op))
      co_return co_await move_one(arm, position(arm) + Eigen::Vector3d(0, 0, lift->height_m), context, run);
    if (const auto* turn = std::get_if<RotateWrist>(&step.op))
      co_return co_await rotate(arm, turn->angle_rad, context, run);
    if (const auto* grip = std::get_if<SetGripper>(&step.op))
      co_return co_await set_gripper(arm, grip->command == GripperCommand::close ? 1.0 : -1.0, context, run);
    if (const auto* back = std::get_if<Retreat>(&step.op)) co_return co_await retreat(arm, *back, context, run);
    if (const auto* both = std::get_if<MoveBothArms>(&step.op)) {
      if (arms_.size() < 2) {
        run.refusal = "move_both_arms needs two arms";
        co_return ok();
      }
      std::vector<std::optional<Eigen::Vector3d>> targets(arms_.size());
      const ArmMotion* motions[2] = {&both->left, &both->right};
      for (std::size_t a = 0; a < 2; ++a) {
        const auto& m = motions[a]->motion;
        if (const auto* offset = std::get_if<MoveBy>(&m)) {
          targets[a] = position(static_cast<int>(a)) + offset->offset_m;
        } else {
          std::variant<Eigen::Vector3d, PixelTarget> t;
          if (const auto* p = std::get_if<Eigen::Vector3d>(&m))
            t = *p;
          else
            t = std::get<PixelTarget>(m);
          auto resolved = co_await resolve(t, run.entry.note);
          if (!resolved) {
            run.refusal = resolved.error().message;
            co_return ok();
          }
          targets[a] = *resolved;
        }
      }
      co_return co_await move_arms(targets, context, run);
    }
    if (const auto* a = std::get_if<Act>(&step.op)) co_return co_await act(*a, context, run, report);
    co_return ok();
  }

  E& env_;
  ExecutorLimits limits_;
  std::vector<ArmState> arms_;
  std::vector<double> gripper_;  // the command each arm's gripper is holding: -1 open ... +1 close
  int intervention_ = -1;
  int act_chunks_used_ = 0;
  std::vector<Eigen::Vector3d> visited_;  // positions reached in this intervention [m]
};

}  // namespace spotter
