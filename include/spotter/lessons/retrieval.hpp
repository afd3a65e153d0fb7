#pragma once
// Retrieval of general lessons for one judge call, deterministic: a lesson's keywords are matched as phrases
// against the instruction (its task score) and against the window's situation in words (its situation score: the
// screener's reasons, the diagnosis, the aperture, whether a repair happened). Three slots: task lessons,
// primitive and infra lessons, situation lessons; at most 5 lessons when judging and 8 when repairing. A
// mechanism-only lesson is never shown for a pick-and-place task, nor the reverse. Ties: confidence, then id.
#include <algorithm>
#include <cctype>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/lessons/lesson.hpp"

namespace spotter::lessons {

/// What the tasks of an instruction are: picking and placing, operating a mechanism, or both (a bimanual task).
struct TaskFamilies {
  bool pick_and_place = false;
  bool mechanism = false;
};

/// Lower-case words (runs of letters and digits).
inline std::vector<std::string> words_of(std::string_view text) {
  std::vector<std::string> words;
  std::string word;
  for (const char c : text) {
    if (std::isalnum(static_cast<unsigned char>(c))) {
      word += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    } else if (!word.empty()) {
      words.push_back(std::move(word));
      word.clear();
    }
  }
  if (!word.empty()) words.push_back(std::move(word));
  return words;
}

/// From the instruction's verbs: pick / place / put / move ... to is pick-and-place; open, close, push, pull,
/// turn, press, hold (a door, a drawer, a switch) is a mechanism. Neither: both count (nothing is hidden).
inline TaskFamilies families_of(std::string_view instruction) {
  TaskFamilies f;
  for (const auto& w : words_of(instruction)) {
    if (w == "pick" || w == "place" || w == "put" || w == "move" || w == "carry") f.pick_and_place = true;
    if (w == "open" || w == "close" || w == "closed" || w == "push" || w == "pull" || w == "turn" || w == "press" ||
        w == "hold")
      f.mechanism = true;
  }
  if (!f.pick_and_place && !f.mechanism) f.pick_and_place = f.mechanism = true;
  return f;
}

/// The scope of a lesson learned on a task with this instruction: its family, or any for a task of both.
inline Scope scope_for(std::string_view instruction) {
  const TaskFamilies f = families_of(instruction);
  return f.pick_and_place && !f.mechanism   ? Scope::pick_and_place
         : f.mechanism && !f.pick_and_place ? Scope::mechanism
                                            : Scope::any;
}

inline bool visible(const Lesson& lesson, TaskFamilies f) {
  switch (lesson.scope) {
    case Scope::pick_and_place:
      return f.pick_and_place;
    case Scope::mechanism:
      return f.mechanism;
    case Scope::any:
      break;
  }
  return true;
}

/// The window in words, for the situation score.
struct Situation {
  std::string instruction;
  std::string evidence;         // the screener's reasons, the trigger, a diagnosis, a repair's log
  bool gripper_closed = false;  // the hand's command at the window's end
  bool holding = false;         // ... and something between the fingers
  bool after_intervention = false;

  /// The evidence with the aperture and repair state as words ("gripper closed, empty hand, after a repair").
  std::string text() const {
    std::string t = evidence;
    t += gripper_closed ? " gripper closed" : " gripper open";
    t += holding ? " holding" : " empty hand";
    if (after_intervention) t += " after a repair";
    return t;
  }
};

enum class CallKind { judging, repairing };

struct RetrievalLimits {
  int judging = 5;
  int repairing = 8;
};

/// How many of the keywords occur in the text, each as a whole phrase of words.
inline int matches(const std::vector<std::string>& keywords, const std::vector<std::string>& text_words) {
  int n = 0;
  for (const auto& keyword : keywords) {
    const auto phrase = words_of(keyword);
    if (phrase.empty() || phrase.size() > text_words.size()) continue;
    for (std::size_t i = 0; i + phrase.size() <= text_words.size(); ++i)
      if (std::equal(phrase.begin(), phrase.end(), text_words.begin() + static_cast<std::ptrdiff_t>(i))) {
        ++n;
        break;
      }
  }
  return n;
}

/// A retrieved lesson and how it matched.
struct Retrieved {
  const Lesson* lesson = nullptr;
  int task_score = 0;       // keywords found in the instruction
  int situation_score = 0;  // keywords found in the situation's words
};

/// The lessons for one call, in slot order (task, primitive and infra, situation), none twice.
inline std::vector<Retrieved> retrieve(const Library& library, const Situation& situation, CallKind call,
                                       RetrievalLimits limits = {}) {
  struct Scored {
    const Lesson* lesson;
    int task, situation;
  };
  const TaskFamilies families = families_of(situation.instruction);
  const auto instruction_words = words_of(situation.instruction);
  const auto situation_words = words_of(situation.text());
  std::vector<Scored> scored;
  for (const auto& lesson : library.lessons)
    if (visible(lesson, families))
      scored.push_back(
          {&lesson, matches(lesson.keywords, instruction_words), matches(lesson.keywords, situation_words)});
  // Best first: the slot's score, then the other, then confidence, then id (the library is sorted by id).
  const auto order = [](auto key) {
    return [key](const Scored& a, const Scored& b) {
      if (key(a) != key(b)) return key(a) > key(b);
      if (a.task + a.situation != b.task + b.situation) return a.task + a.situation > b.task + b.situation;
      if (a.lesson->confidence != b.lesson->confidence) return a.lesson->confidence > b.lesson->confidence;
      return a.lesson->id < b.lesson->id;
    };
  };
  const int limit = call == CallKind::judging ? limits.judging : limits.repairing;
  // Quotas: judging 2 task and 1 primitive/infra lessons, repairing 3 and 3; situation lessons fill the rest, then
  // any matched lesson the quotas left out.
  const int task_quota = call == CallKind::judging ? 2 : 3;
  const int primitive_quota = call == CallKind::judging ? 1 : 3;
  std::vector<Retrieved> out;
  const auto taken = [&](const Lesson* l) {
    return std::any_of(out.begin(), out.end(), [l](const Retrieved& r) { return r.lesson == l; });
  };
  const auto take = [&](auto eligible, auto key, int quota) {
    std::vector<Scored> pool;
    for (const auto& s : scored)
      if (eligible(s) && !taken(s.lesson)) pool.push_back(s);
    std::stable_sort(pool.begin(), pool.end(), order(key));
    for (const auto& s : pool) {
      if (quota <= 0 || static_cast<int>(out.size()) >= limit) break;
      out.push_back({s.lesson, s.task, s.situation});
      --quota;
    }
  };
  const auto is_primitive = [](const Scored& s) {
    return s.lesson->kind == LessonKind::primitive || s.lesson->kind == LessonKind::infra;
  };
  const auto task_key = [](const Scored& s) { return s.task; };
  const auto situation_key = [](const Scored& s) { return s.situation; };
  const auto total_key = [](const Scored& s) { return s.task + s.situation; };
  take([&](const Scored& s) { return !is_primitive(s) && s.task > 0; }, task_key, task_quota);
  // A primitive lesson needs a match when judging; a repair uses primitives, so it may come unmatched then.
  take([&](const Scored& s) { return is_primitive(s) && (call == CallKind::repairing || s.task + s.situation > 0); },
       total_key, primitive_quota);
  take([&](const Scored& s) { return !is_primitive(s) && s.situation > 0; }, situation_key, limit);
  take([&](const Scored& s) { return s.task + s.situation > 0; }, total_key, limit);  // what the quotas left
  return out;
}

/// The retrieved lessons as prompt text.
inline std::string lessons_text(const std::vector<Retrieved>& selected) {
  std::string out;
  for (const auto& r : selected) {
    const Lesson* l = r.lesson;
    out += "- [" + l->id + "] " + l->title + " (" + std::string(to_string(l->kind)) + ", " +
           std::string(to_string(l->confidence)) + ")\n";
    out += "  When: " + l->applies_when + "\n  " + l->conclusion + "\n  How to apply: " + l->how_to_apply + "\n";
  }
  return out;
}

/// The titles of every lesson visible for the instruction, sent once with the briefing.
inline std::string title_index(const Library& library, std::string_view instruction) {
  const TaskFamilies families = families_of(instruction);
  std::string out;
  for (const auto& l : library.lessons)
    if (visible(l, families)) out += "- [" + l.id + "] " + l.title + "\n";
  return out;
}

}  // namespace spotter::lessons
