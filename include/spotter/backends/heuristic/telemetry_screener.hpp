#pragma once
// The no-network screener of the embedded world: risk from telemetry, gripper events and the wrist cameras.
#include <string>
#include <vector>

#include "spotter/backends/heuristic/evidence.hpp"

namespace spotter::heuristic {

struct ScreenerThresholds {
  double empty_mm = default_empty_grasp_mm;  // closed below this: nothing in the hand
  double stall_travel_m = 0.005;             // moved less than this ...
  double stall_command_m = 0.02;             // ... while commanded more than this
  double open_mm = 62.0;                     // wider than this is open, not holding (fully open is 70 mm)
  double drop_height_m = 0.10;               // letting go above this (the table is z = 0) is a drop, not a placement
  double min_pull_m = 0.10;  // a drawer opens at least this far: letting go of its handle sooner is stopping short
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
      for (const auto& e : chunk->gripper_events) {
        const auto arm = static_cast<std::size_t>(e.arm);
        if (e.kind == GripperEventKind::closed && e.aperture_mm < t_.empty_mm)
          raise(s, 8,
                fmt::format("the gripper{} closed on nothing ({:.0f} mm) at step {}", of_arm(e.arm), e.aperture_mm,
                            e.step));
        if (e.kind == GripperEventKind::opened && arm < chunk->arms.size() &&
            chunk->arms[arm].aperture_start_mm < t_.empty_mm)
          raise(s, 6, fmt::format("the gripper{} opened at step {} with nothing in it", of_arm(e.arm), e.step));
        if (drop(*chunk, e))
          raise(s, 7,
                fmt::format("the gripper let go of something {:.0f} cm above the table at step {}",
                            100 * e.ee_position_m.z(), e.step));
      }
      for (std::size_t i = 0; i < chunk->arms.size(); ++i) {
        const auto& a = chunk->arms[i];
        if (a.gripper_command > 0 && a.aperture_mm < t_.empty_mm && a.achieved_travel_m > 0.03)
          raise(s, 6, fmt::format("moving with the gripper{} closed on nothing", of_arm(static_cast<int>(i))));
        if (a.commanded_translation_m.norm() > t_.stall_command_m && a.achieved_travel_m < t_.stall_travel_m)
          raise(s, 4, fmt::format("commanded motion but the arm{} did not move", of_arm(static_cast<int>(i))));
      }
    }
    if (transitions >= 3) raise(s, 4, "the gripper opened and closed repeatedly");
    // Holding something of another colour than the instruction's object, now or in the last few chunks (the
    // judge needs two flags; by the second the policy may have put it down).
    const auto targets = arm_targets(episode.instruction);
    for (std::size_t arm = 0; arm < targets.size() && !window.empty(); ++arm)
      if (const auto& target = targets[arm]; target && !target->handle)
        for (const auto& chunk : recorded_chunks(window, episode))
          if (chunk->index <= window.last_index() && chunk->index >= window.first_index() - 4)
            if (const auto other = holds_other(*chunk, target->colour, t_.empty_mm, t_.open_mm, static_cast<int>(arm)))
              raise(s, 7,
                    fmt::format("the hand{} held something {} in chunk {}, not the {} object",
                                of_arm(static_cast<int>(arm)), *other, chunk->index, target->colour.word));
    // A drop just before this window, and that hand still open: still a risk (the judge needs two flags).
    const auto still_open = [&](int arm) {
      const auto& arms = window.chunks.back()->arms;
      return arm >= 0 && static_cast<std::size_t>(arm) < arms.size() &&
             arms[static_cast<std::size_t>(arm)].gripper_command < 0;
    };
    if (!window.empty())
      for (const auto& chunk : episode.history)
        if (chunk->index < window.first_index() && chunk->index >= window.first_index() - 4)
          for (const auto& e : chunk->gripper_events)
            if (drop(*chunk, e) && still_open(e.arm))
              raise(s, 7,
                    fmt::format("the hand is still empty since it let go of something in the air at step {}", e.step));
    // A handle let go of before the drawer came far (and, just before the window, the hand still open).
    const auto handle_arm = [&](int arm) {
      const auto a = static_cast<std::size_t>(arm);
      return a < targets.size() && targets[a] && targets[a]->handle;
    };
    if (!window.empty())
      for (const ShortPull& p : short_pulls(recorded_chunks(window, episode), t_.empty_mm, t_.open_mm, t_.min_pull_m)) {
        if (!handle_arm(p.arm)) continue;
        if (p.chunk >= window.first_index() && p.chunk <= window.last_index())
          raise(s, 7,
                fmt::format("the gripper{} let go of the handle {:.0f} cm into the pull at step {}", of_arm(p.arm),
                            100 * p.pulled_m, p.step));
        else if (p.chunk < window.first_index() && p.chunk >= window.first_index() - 4 && still_open(p.arm))
          raise(s, 7,
                fmt::format("the hand{} is still open since it let go of the handle {:.0f} cm into the pull",
                            of_arm(p.arm), 100 * p.pulled_m));
      }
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
  bool drop(const ChunkRecord& chunk, const GripperEvent& e) const {
    return let_go_in_air(chunk, e, t_.empty_mm, t_.open_mm, t_.drop_height_m);
  }
  // " of arm N" after the first arm (a one-arm robot's messages stay as they were).
  static std::string of_arm(int arm) { return arm == 0 ? "" : fmt::format(" of arm {}", arm); }
  static void raise(Screening& s, int risk, std::string why) {
    if (risk > s.risk) {
      s.risk = risk;
      s.reason = std::move(why);
    }
  }
  ScreenerThresholds t_;
};

static_assert(Screener<TelemetryScreener>);

}  // namespace spotter::heuristic
