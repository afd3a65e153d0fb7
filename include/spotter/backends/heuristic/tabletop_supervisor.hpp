#pragma once
// A no-network supervisor for the embedded world: a screener that scores risk from telemetry and gripper
// events, and a judge that confirms a missed grasp from sensor evidence only (telemetry and camera images; it
// never reads simulator state or the oracle) and repairs it with primitives: find the named object in a camera
// image by colour, open, move above its pixel (the executor back-projects it with depth), descend, close, lift,
// hand back. It states an expectation and checks it in the verification window; after a failed expectation it
// tries a different kind of repair (the other camera). On tasks it does not understand (the drawer) it says ok.
#include <fmt/format.h>

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "spotter/concepts.hpp"

namespace spotter::heuristic {

struct ScreenerThresholds {
  double empty_mm = 12.0;         // closed below this: nothing in the hand
  double stall_travel_m = 0.005;  // moved less than this ...
  double stall_command_m = 0.02;  // ... while commanded more than this
};

/// Screener from telemetry: closed on nothing, carrying nothing, a stall, repeated opening and closing.
class TelemetryScreener {
 public:
  explicit TelemetryScreener(ScreenerThresholds t = {}) : t_(t) {}

  task<result<Screening>> screen(const Window& window, const EpisodeView&) {
    Screening s;
    s.risk = 1;
    s.reason = "routine motion";
    int transitions = 0;
    for (const auto& chunk : window.chunks) {
      transitions += static_cast<int>(chunk->gripper_events.size());
      for (const auto& e : chunk->gripper_events)
        if (e.kind == GripperEventKind::closed && e.aperture_mm < t_.empty_mm)
          raise(s, 8, fmt::format("the gripper closed on nothing ({:.0f} mm) at step {}", e.aperture_mm, e.step));
      if (chunk->arms.empty()) continue;
      const auto& a = chunk->arms.front();
      if (a.gripper_command > 0 && a.aperture_mm < t_.empty_mm && a.achieved_travel_m > 0.03)
        raise(s, 6, "moving with the gripper closed on nothing");
      if (a.commanded_translation_m.norm() > t_.stall_command_m && a.achieved_travel_m < t_.stall_travel_m)
        raise(s, 4, "commanded motion but the arm did not move");
    }
    if (transitions >= 3) raise(s, 4, "the gripper opened and closed repeatedly");
    co_return s;
  }

 private:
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
  double empty_mm = 12.0;
  double held_mm = 20.0;     // the expectation: the gripper holds something wider than this after the lift
  double approach_m = 0.08;  // how far above the object's top surface the approach stops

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
    if (!empty_grasp(in.window)) {
      d.diagnosis = "no evidence of a missed grasp";
      co_return d;
    }
    // The kind of repair: the left camera first; after a failed expectation, the right camera.
    const bool other_camera = !in.failed_repair_kind.empty();
    const std::string camera = other_camera ? "right" : "left";
    const auto pixel = find(in.window, camera, *colour);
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
    // Back up to the recorded hover pose nearest the failed grasp (a recorded pose may be reached from anywhere),
    // open, just above the object's pixel (near the failed grasp, so the move is allowed), down to grasp height
    // (from the object's known size: the pixel lifts to its top surface), close, lift, hand back.
    d.plan.steps.clear();
    if (const auto hover = hover_chunk(in))
      d.plan.steps.push_back(Step{Retreat{RetreatTarget::chunk_pose, *hover}});
    else
      d.plan.steps.push_back(Step{Lift{0.045}});  // within the 5 cm cap
    // (No braced lists in this coroutine: g++ 12 miscompiles them.) The descent is split in two so that each
    // move stays within the translation cap; the review hands back once the plan is complete.
    const double descent = approach_m + colour->top_m - colour->grasp_m;
    d.plan.steps.push_back(Step{SetGripper{GripperCommand::open}});
    d.plan.steps.push_back(Step{MoveTo{PixelTarget{camera, pixel->first, pixel->second, approach_m}}});
    d.plan.steps.push_back(Step{MoveBy{Eigen::Vector3d(0, 0, -descent / 2)}});
    d.plan.steps.push_back(Step{MoveBy{Eigen::Vector3d(0, 0, -descent / 2)}});
    d.plan.steps.push_back(Step{SetGripper{GripperCommand::close}});
    d.plan.steps.push_back(Step{Lift{0.12}});
    current_ = d.plan;
    co_return d;
  }

  task<result<Review>> review(const ReviewInput& in) {
    Review r;
    r.verdict = ReviewVerdict::fixed;
    if (in.report == nullptr) co_return r;
    r.note = std::string(to_string(in.report->stop));
    const auto stop = in.report->stop;
    if (stop == StopReason::target_clipped && !in.report->steps.empty()) {
      // Still on the way: go on from the clipped step (it ran as far as the cap allowed).
      const auto from = static_cast<std::size_t>(in.report->steps.back().step - 1);
      if (from < current_.steps.size() && static_cast<int>(current_.steps.size() - from) <= in.primitives_left) {
        r.verdict = ReviewVerdict::continue_repair;
        r.next.steps.assign(current_.steps.begin() + static_cast<std::ptrdiff_t>(from), current_.steps.end());
        current_ = r.next;
        co_return r;
      }
    }
    if (stop != StopReason::plan_complete && stop != StopReason::hand_back) r.verdict = ReviewVerdict::giveup;
    co_return r;
  }

 private:
  Segment current_;  // the segment of the repair under way

  /// The chunk whose recorded start pose hovers (above 10 cm) closest above the latest empty closure.
  std::optional<int> hover_chunk(const JudgeInput& in) const {
    std::optional<Eigen::Vector3d> closure;
    for (const auto& chunk : in.episode.history)
      for (const auto& e : chunk->gripper_events)
        if (e.kind == GripperEventKind::closed && e.aperture_mm < empty_mm) closure = e.ee_position_m;
    if (!closure) return std::nullopt;
    std::optional<int> best;
    double best_distance = 1e9;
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
  bool empty_grasp(const Window& w) const {
    for (const auto& chunk : w.chunks) {
      for (const auto& e : chunk->gripper_events)
        if (e.kind == GripperEventKind::closed && e.aperture_mm < empty_mm) return true;
      if (!chunk->arms.empty() && chunk->arms.front().gripper_command > 0 && chunk->arms.front().aperture_mm < empty_mm)
        return true;
    }
    return false;
  }
  ExpectationOutcome verify(const Window& w) const {
    if (w.empty() || w.chunks.back()->arms.empty()) return ExpectationOutcome::cannot_tell;
    // Right after the hand-back: closed on something is between the expectation and fully open (70 mm).
    const double aperture = w.chunks.front()->arms.front().aperture_start_mm;
    return aperture > held_mm && aperture < 62.0 ? ExpectationOutcome::held : ExpectationOutcome::failed;
  }
  /// The centroid of the colour's pixels in the latest frame of a camera, as (row, col).
  static std::optional<std::pair<int, int>> find(const Window& w, const std::string& camera, const ColourTarget& c) {
    for (auto chunk = w.chunks.rbegin(); chunk != w.chunks.rend(); ++chunk)
      for (auto frame = (*chunk)->frames.rbegin(); frame != (*chunk)->frames.rend(); ++frame)
        for (const auto& named : frame->images) {
          if (named.camera != camera || named.image.empty()) continue;
          const Image& im = named.image;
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
          // Aim just below the top edge of the blob: that ray meets the object near its top, which lies above
          // its centre (the centroid's ray would meet the side facing the camera).
          const int row = std::min(top + 2, static_cast<int>(rows / count));
          return std::pair<int, int>{row, static_cast<int>(cols / count)};
        }
    return std::nullopt;
  }
};

}  // namespace spotter::heuristic
