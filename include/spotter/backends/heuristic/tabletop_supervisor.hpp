#pragma once
// A no-network supervisor for the embedded world: a screener that scores risk from telemetry and gripper
// events, and a judge that confirms a missed grasp from sensor evidence only (telemetry and camera images; it
// never reads simulator state or the oracle) and repairs it with primitives in up to three segments: back off
// (retreat to a recorded hover pose, or lift), open, move above the object's pixel found by colour (the executor
// back-projects it with depth) and stop for a look; hop on when the 5 cm cap clipped the approach; aim with the
// wrist camera, descend, close, lift, hand back. It states an expectation and checks it in the verification
// window; after a failed expectation it tries a different kind of repair (the other camera). On tasks it does
// not understand (the drawer) it says ok.
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "spotter/concepts.hpp"
#include "spotter/rules/screening_rules.hpp"

namespace spotter::heuristic {

struct ScreenerThresholds {
  double empty_mm = default_empty_grasp_mm;  // closed below this: nothing in the hand
  double stall_travel_m = 0.005;             // moved less than this ...
  double stall_command_m = 0.02;             // ... while commanded more than this
};

/// Screener from telemetry: closed on nothing, carrying nothing, a stall, repeated opening and closing.
class TelemetryScreener {
 public:
  explicit TelemetryScreener(ScreenerThresholds t = {}) : t_(t) {}

  task<result<Screening>> screen(const Window& window, const EpisodeView& episode) {
    Screening s;
    s.risk = 1;
    s.reason = "routine motion";
    int transitions = 0;
    const ChunkRecord* before = previous(window, episode);
    for (const auto& chunk : window.chunks) {
      if (before != nullptr && rules::unsettled_closure_ended_empty(*before, *chunk, t_.empty_mm))
        raise(s, 8,
              fmt::format("the gripper closed on nothing (it came to rest below {:.0f} mm in chunk {})", t_.empty_mm,
                          chunk->index));
      before = chunk.get();
      transitions += static_cast<int>(chunk->gripper_events.size());
      const ArmTelemetry* arm = chunk->arms.empty() ? nullptr : &chunk->arms.front();
      for (const auto& e : chunk->gripper_events) {
        if (e.kind == GripperEventKind::closed && e.aperture_mm < t_.empty_mm)
          raise(s, 8, fmt::format("the gripper closed on nothing ({:.0f} mm) at step {}", e.aperture_mm, e.step));
        if (e.kind == GripperEventKind::opened && arm != nullptr && arm->aperture_start_mm < t_.empty_mm)
          raise(s, 6, fmt::format("the gripper opened at step {} with nothing in it", e.step));
      }
      if (arm == nullptr) continue;
      const auto& a = *arm;
      if (a.gripper_command > 0 && a.aperture_mm < t_.empty_mm && a.achieved_travel_m > 0.03)
        raise(s, 6, "moving with the gripper closed on nothing");
      if (a.commanded_translation_m.norm() > t_.stall_command_m && a.achieved_travel_m < t_.stall_travel_m)
        raise(s, 4, "commanded motion but the arm did not move");
    }
    if (transitions >= 3) raise(s, 4, "the gripper opened and closed repeatedly");
    co_return s;
  }

 private:
  // The chunk that ran just before the window, from the history.
  static const ChunkRecord* previous(const Window& window, const EpisodeView& episode) {
    if (window.empty()) return nullptr;
    for (std::size_t i = episode.history.size(); i-- > 1;)
      if (episode.history[i] == window.chunks.front()) return episode.history[i - 1].get();
    return nullptr;
  }
  static void raise(Screening& s, int risk, std::string why) {
    if (risk > s.risk) {
      s.risk = risk;
      s.reason = std::move(why);
    }
  }
  ScreenerThresholds t_;
};

struct ColourTarget {
  std::string name;  // as the instruction says it
  std::uint8_t r_min, r_max, g_min, g_max, b_min, b_max;
  double top_m;    // height of its top above the table [m] (its size, not its pose)
  double grasp_m;  // end-effector height for a grasp [m]
};

/// The judge of the embedded world: sensor evidence only.
class VisionJudge {
 public:
  double empty_mm = default_empty_grasp_mm;
  double held_mm = 20.0;    // the expectation: the gripper holds something wider than this after the lift
  double open_mm = 62.0;    // closed but this wide: the fingers are blocked, not holding (fully open is 70 mm)
  double descent_m = 0.05;  // the approach stops this far above the grasp height (one relaxed move down)
  double hop_m = 0.045;     // a short move, under the 5 cm cap
  double reach_m = 0.075;   // a target this close to a visited position is within the relaxed cap (8 cm)
  int recent_chunks = 4;    // telemetry before the window that still counts as evidence
  double turn_rad = 0.3;    // the other kind of grasp: the fingers turned by this much (under the 0.35 rad cap)

  task<result<Decision>> decide(const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = verify(in.window);
      d.diagnosis =
          fmt::format("verification: {}",
                      *d.expectation_check == ExpectationOutcome::held ? "the object is held" : "the hand is empty");
      co_return d;
    }
    const auto colour = colour_for(in.episode.instruction);
    if (!colour) {
      d.diagnosis = "not a pick-and-place task I can repair; nothing to do";
      co_return d;
    }
    if (!empty_grasp(in.window, in.episode)) {
      d.diagnosis = "no evidence of a missed grasp";
      co_return d;
    }
    // The first kind of repair approaches straight from above, seen by the left camera. After a failed
    // expectation it tries another kind: the grasp turned about the approach axis (a new angle of the fingers,
    // not a new offset), aimed with the right camera.
    const bool other_kind = !in.failed_repair_kind.empty();
    const std::string camera = other_kind ? "right" : "left";
    const auto pixel = find_latest(in.window, camera, *colour);
    if (!pixel) {
      d.verdict = Verdict::giveup;
      d.diagnosis =
          fmt::format("the gripper closed on nothing, but I cannot see the {} in the {} camera", colour->name, camera);
      co_return d;
    }
    d.verdict = Verdict::intervene;
    d.diagnosis =
        fmt::format("missed grasp: the fingers closed on nothing; the {} is at pixel ({}, {}) of the {} camera",
                    colour->name, pixel->first, pixel->second, camera);
    d.expectation =
        fmt::format("the gripper holds the {} (aperture above {:.0f} mm) after the lift", colour->name, held_mm);
    // Segment 1, the approach: back up to the recorded hover pose nearest the failed grasp (a recorded pose may
    // be reached from anywhere) unless the hand is already high, open, and move above the object's pixel; then
    // stop for a look with the wrist camera. (No braced lists in this coroutine: g++ 12 miscompiles them.)
    colour_ = *colour;
    stage_ = Stage::approach;
    d.plan.steps.clear();
    if (const auto hover = hover_chunk(in))
      d.plan.steps.push_back(Step{Retreat{RetreatTarget::chunk_pose, *hover}});
    else if (hand_height(in.episode) < 0.10)
      d.plan.steps.push_back(Step{Lift{0.045}});  // within the 5 cm cap
    d.plan.steps.push_back(Step{SetGripper{GripperCommand::open}});
    if (other_kind) d.plan.steps.push_back(Step{RotateWrist{turn_rad}});
    Step approach{MoveTo{PixelTarget{camera, pixel->first, pixel->second, approach_dz()}}};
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
    const bool look = in.segments_left >= 2;  // room for a look with the wrist camera before the grasp
    if (report.stop == StopReason::target_clipped && !report.steps.empty() && report.steps.back().op == "move_to") {
      // Still on the way: the cap let it go part of the way. Short hops (never clipped) bring the approach
      // point within reach of a visited position, then the move goes all the way.
      const ExecutedStep& last = report.steps.back();
      const Eigen::Vector3d to_go = last.requested_m - last.after_m;
      const int hops = static_cast<int>(std::ceil(std::max(0.0, to_go.norm() - reach_m) / hop_m));
      if (in.primitives_left < hops + 1 + (look ? 0 : 3)) co_return r;
      r.verdict = ReviewVerdict::continue_repair;
      for (int h = 0; h < hops; ++h) r.next.steps.push_back(Step{MoveBy{to_go * (hop_m / to_go.norm())}});
      Step approach{MoveTo{last.requested_m}};
      approach.checkpoint = look;
      r.next.steps.push_back(std::move(approach));
      if (look) {
        r.note += "; on to the approach point";
        co_return r;
      }
      stage_ = Stage::grasp;
      append_grasp(r.next, std::nullopt);
      r.note += "; on to the approach point and down (no segment left for a look)";
      co_return r;
    }
    if (!complete || in.primitives_left < 3) co_return r;
    // Above the object: aim with the wrist camera, which looks straight down at its top; without it, go
    // straight down. Then close and lift.
    stage_ = Stage::grasp;
    r.verdict = ReviewVerdict::continue_repair;
    const Image* wrist = in.checkpoint.image("wrist");
    const auto pixel = wrist == nullptr ? std::nullopt : find(*wrist, colour_, false);
    append_grasp(r.next, pixel);
    r.note += pixel ? "; aiming with the wrist camera" : "; the wrist camera does not see it, going straight down";
    co_return r;
  }

 private:
  enum class Stage { approach, grasp };
  Stage stage_ = Stage::approach;
  ColourTarget colour_{};

  // The approach point above the pixel's surface point: descent_m above the grasp height.
  double approach_dz() const { return colour_.grasp_m + descent_m - colour_.top_m; }

  // Down to the grasp (at the wrist camera's pixel of the object, or straight down), close, lift.
  void append_grasp(Segment& segment, const std::optional<std::pair<int, int>>& wrist_pixel) const {
    if (wrist_pixel)
      segment.steps.push_back(
          Step{MoveTo{PixelTarget{"wrist", wrist_pixel->first, wrist_pixel->second, colour_.grasp_m - colour_.top_m}}});
    else
      segment.steps.push_back(Step{MoveBy{Eigen::Vector3d(0, 0, -descent_m)}});
    segment.steps.push_back(Step{SetGripper{GripperCommand::close}});
    segment.steps.push_back(Step{Lift{0.12}});
  }

  // The hand's height at the latest chunk boundary [m].
  static double hand_height(const EpisodeView& episode) {
    if (episode.history.empty() || episode.history.back()->end_pose.empty()) return 0.0;
    return episode.history.back()->end_pose.front().translation().z();
  }

  /// The chunk whose recorded start pose hovers (above 10 cm) closest above the latest closure of the gripper,
  /// if one hovers within 8 cm of it (a pose farther away would only lengthen the approach).
  std::optional<int> hover_chunk(const JudgeInput& in) const {
    std::optional<Eigen::Vector3d> closure;
    for (const auto& chunk : in.episode.history)
      for (const auto& e : chunk->gripper_events)
        if (e.kind == GripperEventKind::closed) closure = e.ee_position_m;
    if (!closure) return std::nullopt;
    std::optional<int> best;
    double best_distance = 0.08;
    for (const auto& chunk : in.episode.history) {
      if (chunk->start_pose.empty() || chunk->start_pose.front().translation().z() < 0.10) continue;
      const double d = (chunk->start_pose.front().translation() - *closure).head<2>().norm();
      if (d < best_distance) {
        best_distance = d;
        best = chunk->index;
      }
    }
    return best;
  }

  static std::optional<ColourTarget> colour_for(std::string_view instruction) {
    if (instruction.find("lime") != std::string_view::npos)
      return ColourTarget{"lime", 40, 150, 150, 255, 0, 90, 0.05, 0.035};
    if (instruction.find("cube") != std::string_view::npos)
      return ColourTarget{"cube", 150, 255, 0, 70, 0, 70, 0.04, 0.035};
    if (instruction.find("can") != std::string_view::npos)
      return ColourTarget{"can", 0, 90, 30, 120, 140, 255, 0.08, 0.045};
    return std::nullopt;
  }
  /// Evidence of a missed grasp in the window or the telemetry of the chunks just before it: a closure that
  /// settled on nothing, or telemetry closed on nothing — unless the hand holds something now.
  bool empty_grasp(const Window& w, const EpisodeView& episode) const {
    if (w.empty() || w.chunks.back()->arms.empty()) return false;
    const auto& now = w.chunks.back()->arms.front();
    const auto held = [&](double mm) { return mm >= empty_mm && mm < open_mm; };
    if (now.gripper_command > 0 && held(now.aperture_start_mm) && held(now.aperture_mm)) return false;
    const auto missed = [&](const ChunkRecord& chunk) {
      for (const auto& e : chunk.gripper_events)
        if (e.kind == GripperEventKind::closed && e.aperture_mm < empty_mm) return true;
      return !chunk.arms.empty() && chunk.arms.front().gripper_command > 0 && chunk.arms.front().aperture_mm < empty_mm;
    };
    for (const auto& chunk : w.chunks)
      if (missed(*chunk)) return true;
    const int first = w.chunks.front()->index - recent_chunks;
    for (const auto& chunk : episode.history)
      if (chunk->index >= first && chunk->index < w.chunks.front()->index && missed(*chunk)) return true;
    return false;
  }
  ExpectationOutcome verify(const Window& w) const {
    if (w.empty() || w.chunks.back()->arms.empty()) return ExpectationOutcome::cannot_tell;
    // Right after the hand-back: closed on something is between the expectation and fully open (70 mm).
    const double aperture = w.chunks.front()->arms.front().aperture_start_mm;
    return aperture > held_mm && aperture < open_mm ? ExpectationOutcome::held : ExpectationOutcome::failed;
  }
  /// The colour's pixel in the latest frame of a camera in the window, as (row, col).
  static std::optional<std::pair<int, int>> find_latest(const Window& w, const std::string& camera,
                                                        const ColourTarget& c) {
    for (auto chunk = w.chunks.rbegin(); chunk != w.chunks.rend(); ++chunk)
      for (auto frame = (*chunk)->frames.rbegin(); frame != (*chunk)->frames.rend(); ++frame)
        for (const auto& named : frame->images)
          if (named.camera == camera && !named.image.empty()) return find(named.image, c, true);
    return std::nullopt;
  }
  /// The centroid of the colour's pixels, as (row, col). From a side view (near_top), aim just below the top
  /// edge of the blob instead: that ray meets the object near its top, while the centroid's ray would meet the
  /// side facing the camera.
  static std::optional<std::pair<int, int>> find(const Image& im, const ColourTarget& c, bool near_top) {
    long long rows = 0, cols = 0, count = 0;
    int top = im.height;
    for (int y = 0; y < im.height; ++y)
      for (int x = 0; x < im.width; ++x) {
        const std::uint8_t* p =
            im.rgb.get() +
            (static_cast<std::size_t>(y) * static_cast<std::size_t>(im.width) + static_cast<std::size_t>(x)) * 3;
        if (p[0] >= c.r_min && p[0] <= c.r_max && p[1] >= c.g_min && p[1] <= c.g_max && p[2] >= c.b_min &&
            p[2] <= c.b_max) {
          rows += y;
          cols += x;
          ++count;
          top = std::min(top, y);
        }
      }
    if (count < 4) return std::nullopt;
    const int centre = static_cast<int>(rows / count);
    return std::pair<int, int>{near_top ? std::min(top + 2, centre) : centre, static_cast<int>(cols / count)};
  }
};

static_assert(Screener<TelemetryScreener> && Judge<VisionJudge>);

}  // namespace spotter::heuristic
