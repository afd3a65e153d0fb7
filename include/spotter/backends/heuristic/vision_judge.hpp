#pragma once
// The no-network judge of the embedded world: it confirms a failure from sensor evidence and repairs it with
// primitives (the umbrella header tabletop_supervisor.hpp says what it does).
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "spotter/backends/heuristic/evidence.hpp"
#include "spotter/backends/heuristic/judge_choices.hpp"
#include "spotter/lessons/retrieval.hpp"

namespace spotter::heuristic {

/// The judge of the embedded world: sensor evidence only. It reads the instruction's colour words ("the green
/// lime", "the white plate", "its yellow handle"), finds their regions in the camera images, and takes heights
/// from depth (the executor back-projects its pixels; the height of the point it reached is the object's top).
/// What it knows besides the sensors is the robot: the table plane is z = 0 of the robot frame and the fingers
/// reach 3 cm below the end-effector point.
class VisionJudge {
 public:
  double empty_mm = default_empty_grasp_mm;
  double held_mm = 20.0;         // the expectation: the gripper holds something wider than this after the lift
  double handle_held_mm = 12.0;  // ... or, on a handle, wider than this
  double open_mm = 62.0;         // closed but this wide: the fingers are blocked, not holding (fully open is 70 mm)
  double above_top_m = 0.03;     // the approach point: this far above the top the side camera saw
  double min_grasp_m = 0.035;    // the lowest grasp: the fingertips (3 cm below the end effector) clear the table
  // A target within 8 cm of a visited position is under the relaxed cap; a move stops up to 1.2 cm short of its
  // target (the servo tolerance): so a final move of 6.5 cm, and hops that advance 5.8 cm, are never clipped.
  double reach_m = 0.065;
  double hop_advance_m = 0.058;
  double descent_m = 0.075;                // the longest move down onto an object from the approach point
  double handle_grip_below_top_m = 0.025;  // a handle bar is gripped this far below the top it shows
  double release_height_m = 0.10;          // opening with something in the hand above this is a drop, not a placement
  double min_pull_m = 0.10;  // a drawer opens at least this far: letting go of its handle sooner is stopping short
  int recent_chunks = 4;     // telemetry before the window that still counts as evidence
  double turn_rad = 0.3;     // the other kind of grasp: the fingers turned by this much (under the 0.35 rad cap)
  // General lessons, retrieved for each call like a VLM judge's; the choices of those retrieved apply.
  std::shared_ptr<const lessons::Library> library;
  std::vector<std::string> trial_choices;  // the learning mode's trial: set whatever is retrieved (after it)

  task<result<Decision>> decide(const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = verify(in.window);
      d.diagnosis = fmt::format("verification: {}",
                                *d.expectation_check == ExpectationOutcome::held ? "it is held" : "the hand is empty");
      co_return d;
    }
    choose(in);
    const auto targets = arm_targets(in.episode.instruction);
    // The evidence, arm by arm (arm 0 first), most specific first: (an object) a held object of another colour
    // (seen by that arm's wrist camera), a drop short of the place; a grasp that closed on nothing.
    std::string what;
    std::optional<RepairTarget> target;
    bool seen_colour = false;
    for (std::size_t a = 0; a < targets.size() && what.empty(); ++a) {
      if (!targets[a]) continue;
      seen_colour = true;
      const RepairTarget& t = *targets[a];
      const int arm = static_cast<int>(a);
      const auto other = t.handle ? std::nullopt : held_other(in.window, in.episode, t.colour, arm);
      if (other) {
        what = fmt::format("wrong object: the hand took something {}, not the {} object", *other, t.colour.word);
      } else if (!t.handle && dropped(in.window, in.episode, arm)) {
        const auto place = targets.size() == 1 ? place_colour(in.episode.instruction) : std::nullopt;
        if (place && on_place(in.window, t.colour, *place)) {
          d.diagnosis = fmt::format("the gripper let go above the table, but the {} object lies on the {} one",
                                    t.colour.word, place->word);
          co_return d;
        }
        what = "premature release: the gripper let go of it in the air, short of the place";
      } else if (empty_grasp(in.window, in.episode, arm)) {
        what =
            t.handle ? "missed handle: the fingers closed on nothing" : "missed grasp: the fingers closed on nothing";
      } else if (const auto pull = t.handle ? stopped_short(in.window, in.episode, arm) : std::nullopt) {
        what =
            fmt::format("stopped short: the hand let go of the handle {:.0f} cm into the pull", 100 * pull->pulled_m);
      }
      if (!what.empty()) {
        target = t;
        arm_ = arm;
        if (targets.size() > 1) what += fmt::format(" (arm {}, the {})", arm, arm == 0 ? "left" : "right");
      }
    }
    if (!seen_colour) {
      d.diagnosis = "no colour I can look for in the instruction (a task I cannot repair); nothing to do";
      co_return d;
    }
    if (what.empty()) {
      d.diagnosis = "no evidence of a missed grasp or a drop";
      co_return d;
    }
    // The first kind of repair approaches straight from above, seen by the left camera (the one that sees the
    // table's front half best). After a failed expectation it tries another kind: the grasp turned about the
    // approach axis (a new angle of the fingers, not a new offset).
    // When the left camera does not see it (the other hand in front of it), the right one.
    const bool failed_before = !in.failed_repair_kind.empty();
    if (failed_before && choices_.give_up_after_failure) {
      d.verdict = Verdict::giveup;
      d.diagnosis = what + "; a repair of this kind failed already, and I do not try another" + lessons_note();
      co_return d;
    }
    const bool other_kind = failed_before != choices_.turn_wrist_first;
    std::string camera = choices_.right_camera_first ? "right" : "left";
    auto pixel = find_latest(in.window, camera, target->colour, !choices_.aim_at_centre);
    if (!pixel) {
      camera = camera == "left" ? "right" : "left";
      pixel = find_latest(in.window, camera, target->colour, !choices_.aim_at_centre);
    }
    if (!pixel) {
      d.verdict = Verdict::giveup;
      d.diagnosis =
          fmt::format("{}, but I cannot see anything {} in the left or the right camera", what, target->colour.word);
      co_return d;
    }
    d.verdict = Verdict::intervene;
    d.diagnosis = fmt::format("{}; the {} region is at pixel ({}, {}) of the {} camera{}", what, target->colour.word,
                              pixel->first, pixel->second, camera, lessons_note());
    d.expectation = target->handle ? fmt::format("the gripper holds the {} handle (aperture above {:.0f} mm)",
                                                 target->colour.word, handle_held_mm)
                                   : fmt::format(
                                         "the gripper holds the {0} object after the lift (aperture above {1:.0f} mm, "
                                         "{0} between the fingers in the wrist camera)",
                                         target->colour.word, held_mm);
    // Segment 1, the approach: back up to the recorded hover pose nearest the failed grasp (a recorded pose may
    // be reached from anywhere) unless the hand is already high, open, and move above the region's pixel; then
    // stop for a look with the wrist camera. (No braced lists in this coroutine: g++ 12 miscompiles them.)
    target_ = *target;
    stage_ = Stage::approach;
    approach_point_.reset();
    d.plan.steps.clear();
    const double hand_z = hand_height(in.episode, arm_);
    if (holds_now(in.window, arm_)) {  // put the wrong object down (lower than the carry height), then the right one
      if (hand_z > 0.10)
        d.plan.steps.push_back(on_arm(MoveBy{Eigen::Vector3d(0, 0, -std::min(reach_m, hand_z - 0.08))}));
    } else if (const auto hover = hover_chunk(in)) {
      d.plan.steps.push_back(on_arm(Retreat{RetreatTarget::chunk_pose, *hover}));
    } else if (hand_z < 0.10) {
      d.plan.steps.push_back(on_arm(Lift{0.045}));  // within the 5 cm cap
    }
    if (gripper_closed(in.window, arm_)) d.plan.steps.push_back(on_arm(SetGripper{GripperCommand::open}));
    if (other_kind) d.plan.steps.push_back(on_arm(RotateWrist{turn_rad}));
    Step approach = on_arm(MoveTo{PixelTarget{camera, pixel->first, pixel->second, above_top_m}});
    approach.checkpoint = true;
    d.plan.steps.push_back(std::move(approach));
    co_return d;
  }

  task<result<Review>> review(const ReviewInput& in) {
    Review r;
    r.verdict = ReviewVerdict::giveup;
    if (in.report == nullptr) co_return r;
    const SegmentReport& report = *in.report;
    r.note = std::string(to_string(report.stop));
    const bool complete = report.stop == StopReason::plan_complete || report.stop == StopReason::checkpoint;
    if (stage_ == Stage::grasp) {
      if (complete || report.stop == StopReason::hand_back) r.verdict = ReviewVerdict::fixed;
      co_return r;
    }
    // The approach point the executor lifted from the pixel: depth put the seen top above_top_m below it.
    for (const auto& step : report.steps)
      if (!approach_point_ && step.op == "move_to") approach_point_ = step.requested_m;
    if (report.stop == StopReason::target_clipped && !report.steps.empty() && report.steps.back().op == "move_to") {
      // Still on the way: the cap let it go part of the way. A route of moves each within the relaxed radius of a
      // recorded or visited position goes the rest (route()).
      const ExecutedStep& last = report.steps.back();
      const std::vector<Eigen::Vector3d> legs = route(in.episode, last.after_m, last.requested_m);
      const int moves = static_cast<int>(legs.size());
      const int grasp_steps = target_.handle ? 2 : 3;  // down, close, lift
      // Room for a look with the wrist camera before the grasp: a segment, and the primitives of the grasp after.
      const bool look = in.segments_left >= 2 && in.primitives_left >= moves + grasp_steps;
      if (in.primitives_left < moves + (look ? 0 : grasp_steps)) co_return r;
      r.verdict = ReviewVerdict::continue_repair;
      for (const auto& leg : legs) r.next.steps.push_back(on_arm(MoveTo{leg}));
      r.next.steps.back().checkpoint = look;
      if (look) {
        r.note += "; on to the approach point";
        co_return r;
      }
      stage_ = Stage::grasp;
      append_grasp(r.next, std::nullopt, last.requested_m.z(), in.primitives_left - moves);
      r.note += "; on to the approach point and down (no segment left for a look)";
      co_return r;
    }
    if (!complete || in.primitives_left < 3) co_return r;
    // Above the object: aim with the wrist camera, which looks straight down at its top; without it, go
    // straight down. Then close (and lift an object).
    stage_ = Stage::grasp;
    r.verdict = ReviewVerdict::continue_repair;
    const Image* wrist = in.checkpoint.image(wrist_camera(arm_));
    const auto pixel =
        wrist == nullptr || !choices_.wrist_camera_aim ? std::nullopt : locate(*wrist, target_.colour, false);
    const double hand_z = report.steps.empty() ? 0.0 : report.steps.back().after_m.z();
    append_grasp(r.next, pixel, hand_z, in.primitives_left);
    r.note += fmt::format(
        "{}; the top seen at {:.3f} m, grasping at {:.3f} m",
        pixel ? "; aiming with the wrist camera" : "; the wrist camera does not see it, going straight down",
        seen_top(), grasp_height());
    co_return r;
  }

 private:
  enum class Stage { approach, grasp };
  Stage stage_ = Stage::approach;
  RepairTarget target_{};
  int arm_ = 0;                       // the arm being repaired
  JudgeChoices choices_;              // this intervention's, from the lessons retrieved when deciding
  std::vector<std::string> applied_;  // the ids of the lessons whose choices apply

  // This intervention's choices: those of the lessons retrieved for the call (from the instruction and the
  // window's evidence in words), then the learning trial's. (Not in the coroutine: g++ 12 miscompiles it there.)
  void choose(const JudgeInput& in) {
    choices_ = JudgeChoices{};
    applied_.clear();
    lessons::Situation situation;
    situation.instruction = std::string(in.episode.instruction);
    situation.evidence = std::string(in.trigger);
    for (const auto& s : in.screenings) situation.evidence += " " + s.reason;
    situation.gripper_closed = gripper_closed(in.window, 0);
    situation.holding = holds_now(in.window, 0);
    situation.after_intervention = in.episode.interventions_used > 0;
    // It acts on a lesson that matched the task (a VLM reads every retrieved one and weighs it itself).
    if (library)
      for (const auto& r : lessons::retrieve(*library, situation, lessons::CallKind::judging))
        if (r.task_score > 0 && !r.lesson->choice.empty() && choices_.apply(r.lesson->choice))
          applied_.push_back(r.lesson->id);
    for (const auto& c : trial_choices) choices_.apply(c);
  }

  std::string lessons_note() const {
    if (applied_.empty()) return "";
    std::string ids;
    for (const auto& id : applied_) ids += (ids.empty() ? "" : ", ") + id;
    return " (lessons: " + ids + ")";
  }

  // A step of the arm being repaired.
  Step on_arm(Primitive op) const {
    Step step{std::move(op)};
    step.arm = arm_;
    return step;
  }
  std::optional<Eigen::Vector3d> approach_point_;  // what the approach's pixel was lifted to [m]

  // The top of the target as depth saw it (the table is z = 0) [m].
  double seen_top() const { return approach_point_ ? approach_point_->z() - above_top_m : min_grasp_m; }
  // Where the end effector closes: a handle bar a little below its top, an object at half its height (no lower
  // than the fingertips allow).
  double grasp_height() const {
    return target_.handle ? std::max(min_grasp_m, seen_top() - handle_grip_below_top_m)
                          : std::max(min_grasp_m, 0.5 * seen_top() + 0.005);
  }

  // Down to the grasp (at the wrist camera's pixel of the top, then straight down the rest, each under the cap),
  // close, and lift an object (a handle stays held for the policy to pull).
  void append_grasp(Segment& segment, const std::optional<std::pair<int, int>>& wrist_pixel, double hand_z,
                    int primitives_left) const {
    const double grasp = grasp_height();
    // The wrist-aimed move stays within the relaxed 8 cm radius of where the hand is (a little aim sideways too).
    const double first = std::max(grasp, hand_z - descent_m);
    if (wrist_pixel)
      segment.steps.push_back(
          on_arm(MoveTo{PixelTarget{wrist_camera(arm_), wrist_pixel->first, wrist_pixel->second, first - seen_top()}}));
    else
      segment.steps.push_back(on_arm(MoveBy{Eigen::Vector3d(0, 0, first - hand_z)}));
    const int tail = target_.handle ? 1 : 2;                   // close, and lift an object
    if (first - grasp > 0.002 && primitives_left >= 2 + tail)  // the rest of the way down, when there is room
      segment.steps.push_back(on_arm(MoveBy{Eigen::Vector3d(0, 0, grasp - first)}));
    segment.steps.push_back(on_arm(SetGripper{GripperCommand::close}));
    if (!target_.handle) segment.steps.push_back(on_arm(Lift{0.12}));
  }

  // The instruction's second colour word: where the object goes ("the white plate").
  static std::optional<ColourWord> place_colour(std::string_view instruction) {
    const auto colours = colours_in(instruction);
    if (colours.size() < 2) return std::nullopt;
    return colours[1];
  }

  // An arm's hand height at the latest chunk boundary [m].
  static double hand_height(const EpisodeView& episode, int arm) {
    const auto a = static_cast<std::size_t>(arm);
    if (episode.history.empty() || episode.history.back()->end_pose.size() <= a) return 0.0;
    return episode.history.back()->end_pose[a].translation().z();
  }
  // An arm's telemetry row in a chunk, if it has one.
  static const ArmTelemetry* row(const ChunkRecord& chunk, int arm) {
    const auto a = static_cast<std::size_t>(arm);
    return arm >= 0 && a < chunk.arms.size() ? &chunk.arms[a] : nullptr;
  }

  /// Waypoints from `from` to `to`, each within reach of a position the executor counts as visited (so none is
  /// clipped by the 5 cm cap): via the recorded position nearest `to` (a chunk boundary pose or a gripper event),
  /// first to a point within reach of it and no lower than `to`; then hops of hop_advance_m; then `to`.
  std::vector<Eigen::Vector3d> route(const EpisodeView& episode, const Eigen::Vector3d& from,
                                     const Eigen::Vector3d& to) const {
    Eigen::Vector3d anchor = from;
    const auto consider = [&](const Eigen::Vector3d& p) {
      if ((p - to).norm() < (anchor - to).norm()) anchor = p;
    };
    for (const auto& chunk : episode.history) {
      for (const auto& pose : chunk->start_pose) consider(pose.translation());
      for (const auto& pose : chunk->end_pose) consider(pose.translation());
      for (const auto& e : chunk->gripper_events) consider(e.ee_position_m);
    }
    std::vector<Eigen::Vector3d> legs;
    Eigen::Vector3d at = from;
    if (anchor != from && (to - anchor).norm() > reach_m) {
      // Toward `to` from the anchor, as far as the relaxed radius allows at `to`'s height (or the anchor's).
      const double z = std::max(to.z(), anchor.z()), dz = z - anchor.z();
      const Eigen::Vector2d across = (to - anchor).head<2>();
      if (dz < reach_m && across.norm() > 0) {
        const double t = std::min(1.0, std::sqrt(reach_m * reach_m - dz * dz) / across.norm());
        at = Eigen::Vector3d(anchor.x() + t * across.x(), anchor.y() + t * across.y(), z);
        legs.push_back(at);
      }
    } else if (anchor != from) {
      at = anchor;  // `to` itself is within reach of a recorded position
    }
    const Eigen::Vector3d to_go = to - at;
    const int hops = static_cast<int>(std::ceil(std::max(0.0, to_go.norm() - reach_m) / hop_advance_m));
    for (int h = 1; h <= hops; ++h) legs.push_back(at + to_go * (h * hop_advance_m / to_go.norm()));
    legs.push_back(to);
    return legs;
  }

  /// The chunk whose recorded start pose of the repaired arm hovers (above 10 cm) closest above that arm's latest
  /// closure of the gripper, if one hovers within 8 cm of it (a pose farther away would only lengthen the approach).
  std::optional<int> hover_chunk(const JudgeInput& in) const {
    const auto a = static_cast<std::size_t>(arm_);
    std::optional<Eigen::Vector3d> closure;
    for (const auto& chunk : in.episode.history)
      for (const auto& e : chunk->gripper_events)
        if (e.kind == GripperEventKind::closed && e.arm == arm_) closure = e.ee_position_m;
    if (!closure) return std::nullopt;
    std::optional<int> best;
    double best_distance = 0.08;
    for (const auto& chunk : in.episode.history) {
      if (chunk->start_pose.size() <= a || chunk->start_pose[a].translation().z() < 0.10) continue;
      const double d = (chunk->start_pose[a].translation() - *closure).head<2>().norm();
      if (d < best_distance) {
        best_distance = d;
        best = chunk->index;
      }
    }
    return best;
  }

  // The chunks that count as evidence: the window's and the few just before it.
  template <class Test>
  bool in_evidence(const Window& w, const EpisodeView& episode, Test&& test) const {
    for (const auto& chunk : w.chunks)
      if (test(*chunk)) return true;
    const int first = w.chunks.front()->index - recent_chunks;
    for (const auto& chunk : episode.history)
      if (chunk->index >= first && chunk->index < w.chunks.front()->index && test(*chunk)) return true;
    return false;
  }
  static bool gripper_closed(const Window& w, int arm) {
    const ArmTelemetry* now = w.empty() ? nullptr : row(*w.chunks.back(), arm);
    return now != nullptr && now->gripper_command > 0;
  }
  /// Evidence of a wrong object: the wrist camera showed the hand holding something of another colour, in the
  /// window or just before it.
  std::optional<std::string> held_other(const Window& w, const EpisodeView& episode, const ColourWord& colour,
                                        int arm) const {
    if (w.empty()) return std::nullopt;
    std::optional<std::string> seen;
    in_evidence(w, episode, [&](const ChunkRecord& chunk) {
      seen = holds_other(chunk, colour, empty_mm, open_mm, arm);
      return seen.has_value();
    });
    return seen;
  }
  bool holds_now(const Window& w, int arm) const {
    const ArmTelemetry* now = w.empty() ? nullptr : row(*w.chunks.back(), arm);
    const auto held = [&](double mm) { return mm >= empty_mm && mm < open_mm; };
    return now != nullptr && now->gripper_command > 0 && held(now->aperture_start_mm) && held(now->aperture_mm);
  }
  /// Evidence of a missed grasp by an arm: a closure that settled on nothing, or telemetry closed on nothing —
  /// unless that hand holds something now.
  bool empty_grasp(const Window& w, const EpisodeView& episode, int arm) const {
    if (w.empty() || row(*w.chunks.back(), arm) == nullptr || holds_now(w, arm)) return false;
    return in_evidence(w, episode, [&](const ChunkRecord& chunk) {
      for (const auto& e : chunk.gripper_events)
        if (e.arm == arm && e.kind == GripperEventKind::closed && e.aperture_mm < empty_mm) return true;
      const ArmTelemetry* t = row(chunk, arm);
      return t != nullptr && t->gripper_command > 0 && t->aperture_mm < empty_mm;
    });
  }
  /// Evidence of a drop by an arm: its gripper opened with something in it, high above the table, and is open now.
  bool dropped(const Window& w, const EpisodeView& episode, int arm) const {
    if (w.empty() || row(*w.chunks.back(), arm) == nullptr || gripper_closed(w, arm)) return false;
    return in_evidence(w, episode, [&](const ChunkRecord& chunk) {
      for (const auto& e : chunk.gripper_events)
        if (e.arm == arm && let_go_in_air(chunk, e, empty_mm, open_mm, release_height_m)) return true;
      return false;
    });
  }
  /// Evidence of a pull that stopped short: the arm let go of the handle less than min_pull_m from where it closed
  /// on it, in the window or just before it, and the hand is open now.
  std::optional<ShortPull> stopped_short(const Window& w, const EpisodeView& episode, int arm) const {
    if (w.empty() || row(*w.chunks.back(), arm) == nullptr || gripper_closed(w, arm)) return std::nullopt;
    std::optional<ShortPull> latest;
    for (const ShortPull& p : short_pulls(recorded_chunks(w, episode), empty_mm, open_mm, min_pull_m))
      if (p.arm == arm && p.chunk >= w.first_index() - recent_chunks && p.chunk <= w.last_index()) latest = p;
    return latest;
  }
  /// Whether the object's region lies on the place's region in the latest left-camera frame.
  bool on_place(const Window& w, const ColourWord& object, const ColourWord& place) const {
    const Image* left = latest(w, "left");
    if (left == nullptr) return false;
    const auto objects = segment(*left, object), places = segment(*left, place);
    if (objects.empty() || places.empty()) return false;
    const Blob& o = objects.front();
    const Blob& p = places.front();
    const double margin = 2;  // px: the object's bottom edge sits on the place's far rim
    return o.col >= p.left - margin && o.col <= p.right + margin && o.bottom >= p.top - margin &&
           o.bottom <= p.bottom + margin;
  }
  ExpectationOutcome verify(const Window& w) const {
    if (w.empty() || row(*w.chunks.front(), arm_) == nullptr) return ExpectationOutcome::cannot_tell;
    // Right after the hand-back: closed on something is between the expectation and fully open (70 mm).
    const double aperture = row(*w.chunks.front(), arm_)->aperture_start_mm;
    const double at_least = target_.handle ? handle_held_mm : held_mm;
    if (aperture <= at_least || aperture >= open_mm) return ExpectationOutcome::failed;
    // An object: that arm's wrist camera's first look shows its colour between the fingers.
    if (!target_.handle && !w.chunks.front()->frames.empty())
      for (const auto& named : w.chunks.front()->frames.front().images)
        if (named.camera == wrist_camera(arm_) && held_look(named.image, target_.colour).target_share < 0.2)
          return ExpectationOutcome::failed;
    return ExpectationOutcome::held;
  }
  static const Image* latest(const Window& w, const std::string& camera) {
    for (auto chunk = w.chunks.rbegin(); chunk != w.chunks.rend(); ++chunk)
      for (auto frame = (*chunk)->frames.rbegin(); frame != (*chunk)->frames.rend(); ++frame)
        for (const auto& named : frame->images)
          if (named.camera == camera && !named.image.empty()) return &named.image;
    return nullptr;
  }
  /// The colour's aim pixel in the latest frame of a camera in the window, as (row, col).
  static std::optional<std::pair<int, int>> find_latest(const Window& w, const std::string& camera, const ColourWord& c,
                                                        bool near_top) {
    const Image* image = latest(w, camera);
    if (image == nullptr) return std::nullopt;
    return locate(*image, c, near_top);
  }
};

static_assert(Judge<VisionJudge>);

}  // namespace spotter::heuristic
