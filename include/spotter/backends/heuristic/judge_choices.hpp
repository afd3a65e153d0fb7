#pragma once
// The named choices of the no-network judge that a lesson may change (a lesson's `choice` field).
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace spotter::heuristic {

/// The choices the no-network judge makes that a lesson may change (a lesson's `choice` names one; "!name" turns
/// it off). Everything else it does is fixed.
struct JudgeChoices {
  bool right_camera_first = false;     // look.right-camera-first: look for the object in the right camera first
  bool aim_at_centre = false;          // grasp.aim-at-centre: a side view's aim at the region's centre, not its top
  bool turn_wrist_first = false;       // grasp.turn-wrist-first: the first repair turns the fingers
  bool wrist_camera_aim = true;        // grasp.wrist-camera-aim: aim the last move down with the wrist camera
  bool give_up_after_failure = false;  // repair.give-up-after-failed-expectation: no second kind of repair

  /// Sets a named choice ("!name" clears it); false for a name this judge does not know.
  bool apply(std::string_view choice) {
    const bool on = !choice.starts_with('!');
    if (!on) choice.remove_prefix(1);
    for (const auto& [name, field] : table())
      if (choice == name) {
        this->*field = on;
        return true;
      }
    return false;
  }
  static bool on_by_default(std::string_view name) {
    const JudgeChoices defaults;
    for (const auto& [n, field] : table())
      if (n == name) return defaults.*field;
    return false;
  }
  static bool known(std::string_view choice) {
    JudgeChoices c;
    return c.apply(choice);
  }
  /// Every name, in a fixed order (the learning mode tries each against the defaults).
  static std::vector<std::string> names() {
    std::vector<std::string> out;
    for (const auto& entry : table()) out.emplace_back(entry.first);
    return out;
  }

 private:
  using Field = bool JudgeChoices::*;
  static const std::vector<std::pair<std::string_view, Field>>& table() {
    static const std::vector<std::pair<std::string_view, Field>> t = {
        {"look.right-camera-first", &JudgeChoices::right_camera_first},
        {"grasp.aim-at-centre", &JudgeChoices::aim_at_centre},
        {"grasp.turn-wrist-first", &JudgeChoices::turn_wrist_first},
        {"grasp.wrist-camera-aim", &JudgeChoices::wrist_camera_aim},
        {"repair.give-up-after-failed-expectation", &JudgeChoices::give_up_after_failure}};
    return t;
  }
};

}  // namespace spotter::heuristic
