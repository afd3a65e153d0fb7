#pragma once
// General lessons: one Markdown file per lesson. The file opens with a TOML front matter between two `+++` lines
// (id = the file name, kind, an imperative title, when it applies, 5-12 symptom keywords, evidence, confidence,
// related ids; optionally the task family it is for and the choice the no-network judge makes from it), then a
// one-sentence conclusion and the sections `## Why`, `## How to apply`, `## Falsify`. The validator names the file,
// line and field of every problem. Parsing is compiled (spotter::eval; toml++ stays out of users' headers).
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/names.hpp"

namespace spotter::lessons {

enum class LessonKind { primitive, perception, strategy, failure, infra };
enum class Confidence { single_shot, probable, verified };
/// The tasks a lesson is shown for: a mechanism-only lesson is hidden from pick-and-place tasks and vice versa.
enum class Scope { any, pick_and_place, mechanism };

}  // namespace spotter::lessons

namespace spotter {
template <>
struct enum_names<lessons::LessonKind> {
  static constexpr std::array<std::string_view, 5> names{"primitive", "perception", "strategy", "failure", "infra"};
};
static_assert(names_every_enumerator(lessons::LessonKind::infra));
template <>
struct enum_names<lessons::Confidence> {
  static constexpr std::array<std::string_view, 3> names{"single-shot", "probable", "verified"};
};
static_assert(names_every_enumerator(lessons::Confidence::verified));
template <>
struct enum_names<lessons::Scope> {
  static constexpr std::array<std::string_view, 3> names{"any", "pick-and-place", "mechanism"};
};
static_assert(names_every_enumerator(lessons::Scope::mechanism));
}  // namespace spotter

namespace spotter::lessons {

/// One episode that showed the lesson, and what was tried in it.
struct Evidence {
  std::string episode;  // TASK:SEED:EPISODE
  std::string attempt;  // e.g. "the default judge, then the right camera first"
  friend bool operator==(const Evidence&, const Evidence&) = default;
};

struct Lesson {
  std::string id;  // the file name without ".md": lower-case words joined by '-'
  LessonKind kind = LessonKind::strategy;
  std::string title;                  // imperative: "Look with the wrist camera before the last move down"
  std::string applies_when;           // one sentence
  std::vector<std::string> keywords;  // 5-12 symptom keywords, lower case
  std::vector<Evidence> evidence;     // at least one
  Confidence confidence = Confidence::single_shot;
  std::vector<std::string> related;  // ids of other lessons
  Scope scope = Scope::any;
  // What the no-network judge does with it (one of its named choices, "!name" to avoid one); a VLM reads the text.
  std::string choice;
  std::string conclusion;  // one sentence
  std::string why, how_to_apply, falsify;

  friend bool operator==(const Lesson&, const Lesson&) = default;
};

/// A library: lessons sorted by id, and a digest of their files' bytes (part of the config's hash, which every
/// result line records: a changed library is a different configuration).
struct Library {
  std::vector<Lesson> lessons;
  std::string digest;  // 16 hex digits, "" for an empty library
  const Lesson* find(std::string_view id) const;
};

/// Parses one lesson file. Errors read "PATH:LINE: FIELD: what is wrong" and `id` must equal the file's stem.
result<Lesson> parse_lesson(std::string_view text, const std::filesystem::path& path);
/// Every problem of one file, not just the first ("PATH:LINE: FIELD: ..."); empty when it is valid.
std::vector<std::string> validate_lesson(std::string_view text, const std::filesystem::path& path);
/// The file text of a lesson; parse_lesson(format_lesson(l), l.id + ".md") == l.
std::string format_lesson(const Lesson& lesson);

/// Loads every `*.md` of a directory (regular files, not its subdirectories nor symbolic links, at most 1 MiB
/// each). `problems`: each file's own; `related_problems`: related ids that name no lesson of the directory.
struct LoadReport {
  Library library;
  std::vector<std::string> problems;
  std::vector<std::string> related_problems;
};
LoadReport load_library(const std::filesystem::path& dir);
/// load_library, failing with every problem listed when there is one.
result<Library> read_library(const std::filesystem::path& dir);
/// The related ids of `lessons` that name none of them ("DIR/ID.md: related: ...").
std::vector<std::string> unresolved_related(const std::vector<Lesson>& lessons, const std::filesystem::path& dir);

/// A lesson's id from its title: lower-case letters and digits, every other run of characters one '-'
/// ("Look for the can's top" -> "look-for-the-can-s-top").
std::string id_from_title(std::string_view title);

/// The confidence ladder: at least 3 episodes over at least 2 tasks is verified, at least 2 episodes probable.
Confidence confidence_from(const std::vector<Evidence>& evidence);

}  // namespace spotter::lessons
