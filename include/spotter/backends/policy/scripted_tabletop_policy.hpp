#pragma once
// A scripted stand-in for a VLA on the tabletop world, chunked like Cosmos Policy (plans 32 steps, executes 16)
// or pi0.5 (50 / 25). It reads simulator state (it is the policy, not the supervisor), adds seeded noise, and
// fails the way real policies do, at seeded rates, every time it starts a phase: a grasp approach misses (lateral
// offset 3.5-12 cm) or goes for the wrong object; a carry lets go in transport; on the drawer it misses the handle
// (closes in front of it, or pushes beside the drawer), slips off while pulling at an angle, or stops half-way.
// After a failure it replays the shape of a successful trajectory and recovers only by chance. A repair does not
// change it: a grasp a repair handed back is carried with the same chance of a drop, and its next approach can
// miss again. Its draws are keyed by (episode seed, phase, attempt), so two arms of one episode make the same
// draws until their histories differ (the first repair). On the bimanual task it runs one script per robot arm:
// the left arm opens the drawer and holds it (it can miss the handle, slip or stop half-way, and then lets go), the
// right arm picks the object and puts it in the drawer once the drawer is open (it can miss, drop, take the wrong
// object), each with its own draws.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/policy/tabletop_truth.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/concepts.hpp"

namespace spotter::policy {

/// What the stand-in reads of the embedded world (in-process, or on a served world's oracle port).
inline TabletopTruth truth_of(const sim::TabletopWorld& world) {
  TabletopTruth t;
  t.arm = world.arm();
  t.gripper_command = world.gripper_command();
  t.plate = world.plate_position();
  t.handle = world.handle_position();
  for (std::size_t i = 0; i < t.object_names.size(); ++i) {
    t.objects[i] = world.object_position(t.object_names[i]);
    t.held[i] = world.object_held(t.object_names[i]);
  }
  for (int k = 1; k < world.arm_count(); ++k) {
    t.other_arms.push_back(world.arm(k));
    t.other_gripper_commands.push_back(world.gripper_command(k));
    std::array<bool, 3> held{};
    for (std::size_t i = 0; i < t.object_names.size(); ++i) held[i] = world.object_held(t.object_names[i], k);
    t.other_held.push_back(held);
  }
  return t;
}

struct FailureRates {
  double missed_grasp = 0.30;       // per approach: misses the object, or the drawer's handle
  double premature_release = 0.06;  // per carry: lets go in transport; per pull: slips off the handle
  double wrong_object = 0.04;       // per approach: goes for another object
  double stops_early = 0.10;        // per pull or push of the drawer: stops half-way
  double retry_by_chance = 0.25;    // after a failed attempt, chance that it tries again properly
};

/// A uniform draw in [0, 1) keyed by (seed, phase, attempt): splitmix64 of the three.
inline double keyed_draw(std::uint64_t seed, std::uint64_t phase, std::uint64_t attempt) {
  auto mix = [](std::uint64_t z) {
    z += 0x9e3779b97f4a7c15ULL;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
  };
  return static_cast<double>(mix(mix(mix(seed) ^ phase) ^ attempt) >> 11) * 0x1.0p-53;
}

class ScriptedTabletopPolicy {
 public:
  /// Where it reads the simulator's state at each chunk boundary: the in-process world, or a simulator
  /// service's oracle port (the stand-in is privileged; a real VLA reads only the observation).
  using TruthSource = std::function<task<result<TabletopTruth>>()>;

  /// The in-process world's state, read on the caller's thread.
  static TruthSource in_process(const sim::TabletopWorld& world) {
    return [&world]() -> task<result<TabletopTruth>> { co_return truth_of(world); };
  }

  /// Reads the in-process world.
  ScriptedTabletopPolicy(const sim::TabletopWorld& world, std::uint64_t seed, int horizon_steps = 32,
                         int execute_steps = 16, FailureRates rates = {},
                         std::optional<FailureRates> right_arm_rates = std::nullopt)
      : ScriptedTabletopPolicy(world.task(), in_process(world), seed, horizon_steps, execute_steps, rates,
                               right_arm_rates) {}

  /// `right_arm_rates`: on the bimanual task, the right arm's rates when they differ from the left arm's.
  ScriptedTabletopPolicy(sim::TaskSpec task, TruthSource truth, std::uint64_t seed, int horizon_steps = 32,
                         int execute_steps = 16, FailureRates rates = {},
                         std::optional<FailureRates> right_arm_rates = std::nullopt)
      : ScriptedTabletopPolicy(task.arms == 2 ? drawer_role(task) : task, std::move(truth), seed, horizon_steps,
                               execute_steps, rates, 0) {
    if (task.arms == 2) {
      hold_open_ = true;
      sim::TaskSpec place = task;
      place.arms = 1;
      // The right arm's script draws from its own stream of the episode's seed.
      right_.script = std::unique_ptr<ScriptedTabletopPolicy>(
          new ScriptedTabletopPolicy(place, truth_, keyed_draw_bits(seed, phase_right_arm), horizon_steps,
                                     execute_steps, right_arm_rates.value_or(rates), 1));
      right_->into_drawer_ = true;
    }
  }

  enum class Failure { none, missed_grasp, premature_release, wrong_object, stops_early };
  /// Every failure it has drawn so far, in order (approaches, carries, pulls and pushes); never empty. On the
  /// bimanual task: the left arm's (`arm` 0) or the right arm's (1).
  const std::vector<Failure>& failures(int arm = 0) const noexcept {
    return arm == 1 && right_ ? right_->failures_ : failures_;
  }
  /// The failure drawn for its first approach (what the arms share).
  Failure failure() const noexcept { return failures_.front(); }

  task<result<ActionChunk>> infer(const Observation&, std::string_view) {
    result<TabletopTruth> truth = co_await truth_();
    if (!truth) co_return unexpected{truth.error()};
    co_return both_arms(*truth, nullptr);
  }
  /// Real-time chunking: its chunk's first rows are the frozen prefix, and it plans the rest from where the prefix
  /// leaves each arm (it integrates the prefix's commanded motion, as it does its own).
  task<result<ActionChunk>> infer(const Observation&, std::string_view, const ActionPrefix& prefix) {
    result<TabletopTruth> truth = co_await truth_();
    if (!truth) co_return unexpected{truth.error()};
    co_return both_arms(*truth, &prefix.actions);
  }
  /// The chunk it would infer now from `truth`, synchronously (the experiments drive it beside the world).
  ActionChunk next_chunk(const TabletopTruth& truth) { return both_arms(truth, nullptr); }

  /// Asked again from where it is with another seed, as a sampled policy is (the experiments, after restoring the
  /// world and a copy of this script): its later draws come from `seed`, and the phase in progress (an approach, a
  /// carry, a pull or a push) draws its outcome anew, at the same rates as any draw. What it believes (done, given
  /// up) stays.
  void reseed(std::uint64_t seed) {
    seed_ = seed;
    if (approaching_) {
      const int settling = settling_;
      const bool replayed = replayed_;
      failures_.pop_back();  // the redrawn approach replaces the one in progress, which goes on where it is
      begin_approach();
      settling_ = settling;
      replayed_ = replayed;
    } else if (transporting_ && !pulled_open_) {  // (a finished pull holding the drawer open is no phase to redraw)
      const double u = keyed_draw(seed_, phase_carry, static_cast<std::uint64_t>(transport_ - 1));
      const double slips = task_.kind == sim::TaskKind::close_drawer ? 0.0 : rates_.premature_release;
      transport_failure_ = u < slips ? Failure::premature_release
                           : (task_.kind != sim::TaskKind::pick_place && u < slips + rates_.stops_early)
                               ? Failure::stops_early
                               : Failure::none;
      stop_after_m_ = 0.04 + 0.05 * keyed_draw(seed_, phase_distance, static_cast<std::uint64_t>(transport_ - 1));
      failures_.back() = transport_failure_;
    }
    if (right_) right_->reseed(keyed_draw_bits(seed, phase_right_arm));
  }

  /// Whether it conditions on a frozen prefix (it can; a run may turn it off to measure the seam rules).
  bool conditions_on_prefix() const noexcept { return conditions_on_prefix_; }
  void condition_on_prefix(bool on) noexcept { conditions_on_prefix_ = on; }

 private:
  ScriptedTabletopPolicy(sim::TaskSpec task, TruthSource truth, std::uint64_t seed, int horizon_steps,
                         int execute_steps, FailureRates rates, int arm)
      : task_(std::move(task)),
        truth_(std::move(truth)),
        seed_(seed),
        horizon_(horizon_steps),
        execute_(execute_steps),
        rates_(rates),
        arm_(arm) {
    begin_approach();
  }
  // The left arm's part of a bimanual task: open the drawer (and hold it).
  static sim::TaskSpec drawer_role(sim::TaskSpec task) {
    task.kind = sim::TaskKind::open_drawer;
    task.object.clear();
    task.arms = 1;
    return task;
  }
  static std::uint64_t keyed_draw_bits(std::uint64_t seed, std::uint64_t phase) {
    return static_cast<std::uint64_t>(keyed_draw(seed, phase, 0) * 0x1.0p53);
  }
  // 7 columns per arm, arm 0 first; `prefix`: the frozen rows, all arms' columns.
  ActionChunk both_arms(const TabletopTruth& truth, const Eigen::MatrixXd* prefix) {
    std::optional<Eigen::MatrixXd> left, right_prefix;
    if (prefix != nullptr && prefix->cols() >= 7) left = prefix->leftCols(7);
    if (prefix != nullptr && prefix->cols() >= 14) right_prefix = prefix->middleCols(7, 7);
    ActionChunk chunk = chunk_for(truth.seen_by(arm_), left ? &*left : nullptr);
    if (!right_) return chunk;
    const ActionChunk right = right_->chunk_for(truth.seen_by(right_->arm_), right_prefix ? &*right_prefix : nullptr);
    Eigen::MatrixXd actions(horizon_, 14);
    actions << chunk.actions, right.actions;
    chunk.actions = std::move(actions);
    return chunk;
  }

  struct Plan {
    std::vector<Eigen::Vector3d> waypoints;
    double gripper_on_the_way = -1.0;  // -1 open, +1 closed
    double gripper_at_end = -1.0;
    double max_step = 0.45;  // largest action per axis (x 5 cm per step)
    double noise = 0.02;     // its action noise per axis (x 5 cm per step)
  };
  // Follows the plan's waypoints open-loop, as a chunked policy does, with a little seeded noise (keyed by the
  // chunk's number, so the arms share it too). Not a coroutine: the generator would live in the frame.
  ActionChunk chunk_for(const TabletopTruth& seen, const Eigen::MatrixXd* prefix) {
    ActionChunk chunk;
    chunk.actions = Eigen::MatrixXd::Zero(horizon_, 7);
    chunk.execute_steps = execute_;
    // Conditioned on a frozen prefix it plans from the state the prefix leads to, as far as it can tell: the hand
    // where the prefix's commanded motion takes it, the gripper as the prefix leaves it commanded.
    TabletopTruth truth = seen;
    const int frozen = prefix == nullptr ? 0 : static_cast<int>(std::min<Eigen::Index>(prefix->rows(), horizon_));
    Eigen::Vector3d ee = truth.arm.ee_pose.translation();
    for (int i = 0; i < frozen; ++i) {
      chunk.actions.row(i) = prefix->row(i);
      ee += prefix->row(i).head<3>().transpose().cwiseMax(-1).cwiseMin(1) * sim::TabletopWorld::translation_scale_m;
    }
    if (frozen > 0) {
      truth.arm.ee_pose.translation() = ee;
      truth.gripper_command = (*prefix)(frozen - 1, 6);
    }
    const Plan plan = plan_chunk(truth);
    std::mt19937_64 rng(static_cast<std::uint64_t>(keyed_draw(seed_, phase_noise, chunks_++) * 0x1.0p53));
    std::normal_distribution<double> noise(0, plan.noise);
    std::size_t next = 0;
    for (int i = frozen; i < horizon_; ++i) {
      while (next + 1 < plan.waypoints.size() && (plan.waypoints[next] - ee).norm() < 0.008) ++next;
      const bool at_last = next + 1 == plan.waypoints.size() && (plan.waypoints[next] - ee).norm() < 0.008;
      Eigen::Vector3d step = Eigen::Vector3d::Zero();
      if (!plan.waypoints.empty())
        step = ((plan.waypoints[next] - ee) / sim::TabletopWorld::translation_scale_m)
                   .cwiseMax(-plan.max_step)
                   .cwiseMin(plan.max_step);
      // Conditioned on a prefix, its first rows ease in from the prefix's last action (real-time chunking's soft
      // mask over the overlap, in a stand-in's form): no step in the commanded motion at the seam.
      if (frozen > 0 && i - frozen < soft_mask_rows) {
        const double w = static_cast<double>(i - frozen + 1) / (soft_mask_rows + 1);
        for (int k = 0; k < 3; ++k) step[k] = (1 - w) * (*prefix)(frozen - 1, k) + w * step[k];
      }
      for (int k = 0; k < 3; ++k) chunk.actions(i, k) = step[k] + noise(rng);
      ee += step * sim::TabletopWorld::translation_scale_m;  // what it expects to move (the arm tracks its command)
      chunk.actions(i, 6) = (at_last || plan.waypoints.empty()) ? plan.gripper_at_end : plan.gripper_on_the_way;
    }
    return chunk;
  }

  static constexpr int soft_mask_rows = 6;  // conditioned on a prefix: rows that ease in from it

  // The phases whose starts draw (keys of keyed_draw).
  static constexpr std::uint64_t phase_approach = 1, phase_carry = 2, phase_retry = 4, phase_offset = 5,
                                 phase_noise = 6, phase_distance = 7, phase_right_arm = 8;

  // 4 cm: its chunk noise (2 cm per action) must not press the fingertips into the table (they reach 3 cm down).
  static double grasp_height(std::string_view object) { return object == "can" ? 0.045 : 0.04; }

  // A new grasp approach (or handle approach): its failure and its miss offset.
  void begin_approach() {
    const auto n = static_cast<std::uint64_t>(approach_);
    const double u = keyed_draw(seed_, phase_approach, n);
    approach_failure_ = u < rates_.missed_grasp ? Failure::missed_grasp
                        : (task_.kind == sim::TaskKind::pick_place && u < rates_.missed_grasp + rates_.wrong_object)
                            ? Failure::wrong_object
                            : Failure::none;
    const double angle = 2 * M_PI * keyed_draw(seed_, phase_offset, 2 * n);
    const double distance = 0.035 + 0.085 * keyed_draw(seed_, phase_offset, 2 * n + 1);
    miss_offset_ = Eigen::Vector3d(distance * std::cos(angle), distance * std::sin(angle), 0);
    approaching_ = true;
    replayed_ = false;
    settling_ = 0;
    failures_.push_back(approach_failure_);
  }
  // A new carry, pull or push: whether it lets go early (a drop, a slip) or stops half-way, and where.
  void begin_transport(double ee_x) {
    const auto m = static_cast<std::uint64_t>(transport_++);
    const double u = keyed_draw(seed_, phase_carry, m);
    const bool mechanism = task_.kind != sim::TaskKind::pick_place;
    const double slips = task_.kind == sim::TaskKind::close_drawer ? 0.0 : rates_.premature_release;  // a push cannot
    transport_failure_ = u < slips                                       ? Failure::premature_release
                         : (mechanism && u < slips + rates_.stops_early) ? Failure::stops_early
                                                                         : Failure::none;
    stop_after_m_ = 0.04 + 0.05 * keyed_draw(seed_, phase_distance, m);
    pulled_open_ = false;
    transport_start_x_ = ee_x;
    transport_chunks_ = 0;
    transporting_ = true;
    failures_.push_back(transport_failure_);
  }
  // After a failed attempt: one draw decides whether it tries again properly.
  bool retry_drawn() {
    return keyed_draw(seed_, phase_retry, static_cast<std::uint64_t>(retries_++)) < rates_.retry_by_chance;
  }

  std::string target_object() const {
    if (approach_failure_ != Failure::wrong_object) return task_.object;
    return task_.object == "lime" ? "cube" : "lime";
  }

  // Decided once per chunk from the state now (privileged) and the policy's own progress.
  Plan plan_chunk(const TabletopTruth& world) {
    if (task_.kind != sim::TaskKind::pick_place) return drawer_plan(world);
    const Eigen::Vector3d ee = world.arm.ee_pose.translation();
    const Eigen::Vector3d plate = into_drawer_ ? drawer_spot(world) : world.plate;
    const bool closed = world.gripper_command > 0;
    // Into the drawer it carries higher: over the other hand, which holds the drawer open.
    const double carry_z = into_drawer_ ? 0.2 : 0.15;
    const Eigen::Vector3d over_plate(plate.x(), plate.y(), carry_z);
    // Lowered until the object is ~1 cm above the plate (held where it was grasped), or 2 cm above the tray's floor.
    const double floor_z = into_drawer_ ? plate.z() : 0.0;
    const Eigen::Vector3d place(plate.x(), plate.y(), floor_z + grasp_height(task_.object) + 0.02);
    const Eigen::Vector3d hover(ee.x(), ee.y(), std::max(ee.z(), carry_z));
    bool holding = false;
    for (const auto name : TabletopTruth::object_names) holding = holding || (closed && world.holds(name));
    if (holding) {  // carry, lower, release (whatever is in the hand, and however it got there)
      approaching_ = false;
      if (!transporting_) begin_transport(ee.x());
      if (transport_failure_ == Failure::premature_release && ++transport_chunks_ >= 2) {
        transporting_ = false;  // it lets go in transport
        return {{ee}, -1.0, -1.0};
      }
      // Into the drawer only once it is open; until then it waits in front of the cabinet.
      if (into_drawer_ && drawer_opening(world) < 0.12) return {{hover, waiting_spot}, 1.0, 1.0};
      return {{hover, over_plate, place}, 1.0, -1.0};
    }
    if (transporting_) {  // it let go over the plate: as far as it knows, done
      transporting_ = false;
      done_ = (ee.head<2>() - plate.head<2>()).norm() < 0.06;
    }
    // The fingers are still settling (one chunk; blocked fingers after that count as a miss).
    if (closed && world.arm.aperture_mm > 15 && settling_++ < 1) return {{ee}, 1.0, 1.0};
    if (closed) {  // closed on nothing: the shape of success goes on, with nothing in the hand
      approaching_ = false;
      if (!replayed_) {
        replayed_ = true;
        return {{Eigen::Vector3d(ee.x(), ee.y(), 0.15), over_plate, place}, 1.0, -1.0};
      }
      return {{hover}, -1.0, -1.0};
    }
    if (done_ || given_up_) return {{Eigen::Vector3d(ee.x(), ee.y(), 0.2)}, -1.0, -1.0};
    if (!approaching_) {  // after a miss or a drop: it tries again only by chance
      if (!retry_drawn()) {
        given_up_ = true;
        return {{hover}, -1.0, -1.0};
      }
      ++approach_;
      begin_approach();
    }
    const std::string object = target_object();
    const Eigen::Vector3d at = world.object(object);
    if ((at.head<2>() - plate.head<2>()).norm() < 0.06) return {{Eigen::Vector3d(ee.x(), ee.y(), 0.2)}, -1.0, -1.0};
    const Eigen::Vector3d offset = approach_failure_ == Failure::missed_grasp ? miss_offset_ : Eigen::Vector3d::Zero();
    const Eigen::Vector3d spot = at + offset;
    const double z = grasp_height(object);
    return {{Eigen::Vector3d(spot.x(), spot.y(), std::max(0.14, ee.z() > 0.1 ? 0.14 : ee.z())),
             Eigen::Vector3d(spot.x(), spot.y(), z)},
            -1.0,
            1.0};
  }

  // The drawer's opening from where its handle is (privileged: the handle rests at x = 0.74 m closed) [m].
  static double drawer_opening(const TabletopTruth& world) { return 0.74 - world.handle.x(); }
  // Bimanual: where the object goes, the middle of the tray's open part (in front of the cabinet at x = 0.77 m),
  // on its floor (z = 0.035 m).
  static Eigen::Vector3d drawer_spot(const TabletopTruth& world) {
    return {(world.handle.x() + 0.036 + 0.77) / 2, world.handle.y(), 0.035};
  }
  // Clear of the cabinet, of the other hand and of the left camera's line of sight to the handle.
  static inline const Eigen::Vector3d waiting_spot{0.45, 0.2, 0.2};

  // The drawer: approach the handle, then pull it (open) or push the front (close). After it lets go it believes
  // the job done, except after a slip, which it notices (and retries only by chance); a repair that hands back
  // the handle in a closed hand gets pulled again.
  Plan drawer_plan(const TabletopTruth& world) {
    const bool open_task = task_.kind == sim::TaskKind::open_drawer;
    const Eigen::Vector3d ee = world.arm.ee_pose.translation();
    const Eigen::Vector3d handle = world.handle;
    const Eigen::Vector3d up(ee.x() - 0.03, ee.y(), 0.18);
    if (open_task && world.gripper_command > 0) {  // pull
      // A new pull when it starts, or when the hand is far from where its last pull left it (a repair moved it
      // and handed back a new grasp: that pull gets its own draw).
      if (!transporting_ || std::abs(ee.x() - pull_to_x_) > 0.05) {
        approaching_ = false;
        begin_transport(ee.x());
      }
      const double pulled = transport_start_x_ - ee.x();
      if (transport_failure_ != Failure::none && pulled >= stop_after_m_) return {{ee}, -1.0, -1.0};
      if (pulled >= 0.18) {  // done; held open (where the pull ended, so that its noise does not add up)
        pulled_open_ = true;
        if (std::abs(hold_at_.x() - ee.x()) > 0.03) hold_at_ = ee;
        pull_to_x_ = hold_at_.x();
        // Holding still it jitters a quarter as much as moving (at full noise the bar crept out of the fingers
        // within ten chunks in a traced episode).
        return {{hold_at_}, hold_open_ ? 1.0 : -1.0, hold_open_ ? 1.0 : -1.0, 0.45, 0.005};
      }
      const double sideways = transport_failure_ == Failure::premature_release ? 0.04 : 0.0;  // a slip: at an angle
      // Slowly (1 cm per step): the fingers hold the bar by friction. No farther than its full pull (the
      // drawer's stop is 2 cm beyond).
      pull_to_x_ = std::max(ee.x() - 0.08, transport_start_x_ - 0.18);
      return {{Eigen::Vector3d(pull_to_x_, ee.y() + sideways, ee.z())}, 1.0, 1.0, 0.2};
    }
    if (open_task && transporting_) {  // it let go
      transporting_ = false;
      done_ = transport_failure_ != Failure::premature_release;
      return {{up}, -1.0, -1.0};
    }
    if (done_ || given_up_) return {{up}, -1.0, -1.0};
    if (!approaching_ && !transporting_) {  // after a slip: it tries again only by chance
      if (!retry_drawn()) {
        given_up_ = true;
        return {{up}, -1.0, -1.0};
      }
      ++approach_;
      begin_approach();
    }
    const bool missed = approach_failure_ == Failure::missed_grasp;
    const double miss_draw = keyed_draw(seed_, phase_distance, 1000 + static_cast<std::uint64_t>(approach_));
    if (open_task) {  // a miss closes in front of the handle, 3-5 cm short of it
      const double short_m = missed ? 0.03 + 0.02 * miss_draw : 0.0;
      const Eigen::Vector3d grip_at = handle + Eigen::Vector3d(-short_m, 0, 0.005);
      return {{Eigen::Vector3d(grip_at.x(), grip_at.y(), 0.15), grip_at}, -1.0, 1.0};
    }
    // Close: push the drawer's front by the handle; a miss pushes beside the drawer.
    const Eigen::Vector3d offset(0, missed ? -0.15 - 0.02 * miss_draw : 0, 0);
    const Eigen::Vector3d push_from = handle + offset + Eigen::Vector3d(-0.04, 0, 0);
    if (approaching_ && (ee - push_from).norm() < 0.02) {
      approaching_ = false;
      begin_transport(ee.x());
      last_x_ = ee.x();
    }
    if (transporting_) {
      const double pushed = ee.x() - transport_start_x_;
      const bool stuck = ++transport_chunks_ > 1 && std::abs(ee.x() - last_x_) < 0.005;  // against its stop
      last_x_ = ee.x();
      if ((transport_failure_ == Failure::stops_early && pushed >= stop_after_m_) || stuck || pushed >= 0.22) {
        transporting_ = false;
        done_ = true;  // as far as it knows (a slip does not happen on a push)
        return {{up}, -1.0, -1.0};
      }
      return {{Eigen::Vector3d(ee.x() + 0.1, push_from.y(), push_from.z())}, -1.0, -1.0};
    }
    return {{Eigen::Vector3d(push_from.x(), push_from.y(), 0.15), push_from}, -1.0, -1.0};
  }

  sim::TaskSpec task_;
  TruthSource truth_;
  std::uint64_t seed_;
  int horizon_;
  int execute_;
  FailureRates rates_;
  std::uint64_t chunks_ = 0;
  std::vector<Failure> failures_;
  int approach_ = 0;   // approaches started, less one
  int transport_ = 0;  // carries, pulls and pushes started
  int retries_ = 0;
  Failure approach_failure_ = Failure::none;
  Failure transport_failure_ = Failure::none;
  Eigen::Vector3d miss_offset_ = Eigen::Vector3d::Zero();
  double stop_after_m_ = 0.0;
  double transport_start_x_ = 0.0;
  double pull_to_x_ = 0.0;                             // where its last pull chunk was to leave the hand [m]
  Eigen::Vector3d hold_at_ = Eigen::Vector3d::Zero();  // where it holds the drawer open [m]
  double last_x_ = 0.0;
  int transport_chunks_ = 0;
  bool approaching_ = false;
  bool transporting_ = false;
  bool pulled_open_ = false;  // the pull in progress reached its full length (it holds the drawer open now)
  bool replayed_ = false;     // the empty-handed carry after a miss is done
  int settling_ = 0;          // chunks it waited for the fingers to settle
  bool done_ = false;         // it believes the task is done
  bool given_up_ = false;     // it did not draw a retry
  // Bimanual: which robot arm this script drives, whether it holds the drawer open once pulled (the left arm),
  // whether it puts the object in the drawer instead of on the plate (the right arm), and the right arm's script.
  int arm_ = 0;
  bool hold_open_ = false;
  bool into_drawer_ = false;
  /// The right arm's script, copied with the rest (a copy of the policy is its whole state, for the experiments).
  struct RightArm {
    std::unique_ptr<ScriptedTabletopPolicy> script;
    RightArm() = default;
    RightArm(const RightArm& other)
        : script(other.script ? std::make_unique<ScriptedTabletopPolicy>(*other.script) : nullptr) {}
    RightArm& operator=(const RightArm& other) {
      if (this != &other) script = other.script ? std::make_unique<ScriptedTabletopPolicy>(*other.script) : nullptr;
      return *this;
    }
    RightArm(RightArm&&) noexcept = default;
    RightArm& operator=(RightArm&&) noexcept = default;
    ~RightArm() = default;
    ScriptedTabletopPolicy* operator->() const noexcept { return script.get(); }
    explicit operator bool() const noexcept { return script != nullptr; }
  };
  RightArm right_;
  bool conditions_on_prefix_ = true;
};

}  // namespace spotter::policy
template <>
struct spotter::enum_names<spotter::policy::ScriptedTabletopPolicy::Failure> {
  static constexpr std::array<std::string_view, 5> names{"none", "missed_grasp", "premature_release", "wrong_object",
                                                         "stops_early"};
};
static_assert(spotter::names_every_enumerator(spotter::policy::ScriptedTabletopPolicy::Failure::stops_early));
namespace spotter::policy {
static_assert(Policy<ScriptedTabletopPolicy>);

}  // namespace spotter::policy
