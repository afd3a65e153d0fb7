#pragma once
// The example bank of the 1-shot configuration: an exemplar is a folder holding `exemplar.md` (a TOML front matter
// between `+++` lines: id = the folder's name, the episode, task, instruction, policy, family, kind, the images in
// the order they are kept, a score, and whether a person approved it; then a short narrative of the episode: a
// passed window, the fault, the repair, the window after), at most 12 images, and `telemetry.txt` (the trace
// trimmed). Built from learning runs only (`spotter examples build`), approved by a person (`spotter examples
// approve`); an unapproved exemplar is never served. Reading is compiled (spotter::eval); selection is here.
#include <algorithm>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/names.hpp"
#include "spotter/lessons/retrieval.hpp"

namespace spotter::lessons {

enum class ExemplarKind { repair, pass };
/// The families selection falls back on: RoboCasa's groups (a door, a drawer, a switch-like control) and
/// pick-and-place.
enum class TaskFamily { pick_and_place, door, drawer, control };

}  // namespace spotter::lessons

namespace spotter {
template <>
struct enum_names<lessons::ExemplarKind> {
  static constexpr std::array<std::string_view, 2> names{"repair", "pass"};
};
static_assert(names_every_enumerator(lessons::ExemplarKind::pass));
template <>
struct enum_names<lessons::TaskFamily> {
  static constexpr std::array<std::string_view, 4> names{"pick-and-place", "door", "drawer", "control"};
};
static_assert(names_every_enumerator(lessons::TaskFamily::control));
}  // namespace spotter

namespace spotter::lessons {

inline constexpr int max_exemplar_images = 12;

struct ExemplarImage {
  std::string file;                 // in the exemplar's folder
  std::string caption;              // what it shows ("the window the judge was called on")
  std::vector<std::uint8_t> bytes;  // JPEG, read with the bank
  friend bool operator==(const ExemplarImage&, const ExemplarImage&) = default;
};

struct Exemplar {
  std::string id;       // the folder's name
  std::string episode;  // TASK:SEED:EPISODE of a learning run
  std::string task, instruction, policy;
  TaskFamily family = TaskFamily::pick_and_place;
  ExemplarKind kind = ExemplarKind::repair;
  double score = 0;  // shorter and clearer is higher (0..1)
  bool approved = false;
  std::string approved_by;
  std::vector<ExemplarImage> images;  // in the order they are kept: the last ones are dropped first
  std::string narrative;
  std::string telemetry;
};

/// From the instruction's words: a door, a drawer, a control (a switch, a button, a knob, a faucet, a stove) or
/// pick-and-place.
inline TaskFamily family_of(std::string_view instruction) {
  for (const auto& w : words_of(instruction)) {
    if (w == "drawer") return TaskFamily::drawer;
    if (w == "door" || w == "doors") return TaskFamily::door;
    if (w == "switch" || w == "button" || w == "knob" || w == "faucet" || w == "stove" || w == "spout" ||
        w == "press" || w == "lever")
      return TaskFamily::control;
  }
  return TaskFamily::pick_and_place;
}

/// The exemplar for a call: approved ones only, the most relevant first (the same policy and task, then the same
/// task, then the same family, then any), a repair preferred among equally relevant ones, then the higher score,
/// then the id. Null when the bank has no approved exemplar.
inline const Exemplar* select_exemplar(const std::vector<Exemplar>& bank, std::string_view policy,
                                       std::string_view task, std::string_view instruction) {
  const TaskFamily family = family_of(instruction);
  const auto relevance = [&](const Exemplar& e) {
    if (e.task == task && e.policy == policy) return 3;
    if (e.task == task) return 2;
    if (e.family == family) return 1;
    return 0;
  };
  const Exemplar* best = nullptr;
  const auto better = [&](const Exemplar& a, const Exemplar& b) {
    if (relevance(a) != relevance(b)) return relevance(a) > relevance(b);
    if (a.kind != b.kind) return a.kind == ExemplarKind::repair;
    if (a.score != b.score) return a.score > b.score;
    return a.id < b.id;
  };
  for (const auto& e : bank)
    if (e.approved && (best == nullptr || better(e, *best))) best = &e;
  return best;
}

/// The images a prompt may carry: at most `limit`, the last ones dropped first.
inline std::vector<const ExemplarImage*> exemplar_images(const Exemplar& e, int limit) {
  std::vector<const ExemplarImage*> out;
  for (const auto& image : e.images)
    if (static_cast<int>(out.size()) < std::min(limit, max_exemplar_images)) out.push_back(&image);
  return out;
}

}  // namespace spotter::lessons
