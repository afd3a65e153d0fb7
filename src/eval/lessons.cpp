// Lesson files: the TOML front matter through toml++ (its source positions give the lines), the Markdown body by
// hand (four fixed parts; no Markdown library is needed to find a sentence and three headings).
#include <fmt/format.h>

#include <toml++/toml.h>
#include <algorithm>
#include <cctype>
#include <set>

#include "spotter/codec/fnv1a.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/lesson.hpp"
#include "toml_text.hpp"

namespace spotter::lessons {

using eval::detail::toml_quoted;

std::string id_from_title(std::string_view title) {
  std::string out;
  for (const char c : title) {
    if (std::isalnum(static_cast<unsigned char>(c)) && static_cast<unsigned char>(c) < 0x80)
      out += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    else if (!out.empty() && out.back() != '-')
      out += '-';
  }
  while (!out.empty() && out.back() == '-') out.pop_back();
  return out;
}

const Lesson* Library::find(std::string_view id) const {
  for (const auto& lesson : lessons)
    if (lesson.id == id) return &lesson;
  return nullptr;
}

namespace {

bool is_slug(std::string_view s) {
  if (s.empty() || s.front() == '-' || s.back() == '-') return false;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const char c = s[i];
    const bool ok = (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || (c == '-' && s[i - 1] != '-');
    if (!ok) return false;
  }
  return true;
}

// A choice name: dotted slugs ("look.right-camera-first"), optionally negated with '!'.
bool is_choice(std::string_view s) {
  if (!s.empty() && s.front() == '!') s.remove_prefix(1);
  if (s.empty()) return false;
  std::size_t start = 0;
  while (true) {
    const auto dot = s.find('.', start);
    if (!is_slug(s.substr(start, dot == std::string_view::npos ? dot : dot - start))) return false;
    if (dot == std::string_view::npos) return true;
    start = dot + 1;
  }
}

std::string trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return std::string(s);
}

// One sentence: it ends with a full stop (or ! ?) and no terminator inside is followed by a space and a capital.
bool one_sentence(std::string_view s) {
  if (s.empty() || (s.back() != '.' && s.back() != '!' && s.back() != '?')) return false;
  for (std::size_t i = 0; i + 2 < s.size(); ++i)
    if ((s[i] == '.' || s[i] == '!' || s[i] == '?') && s[i + 1] == ' ' &&
        std::isupper(static_cast<unsigned char>(s[i + 2])))
      return false;
  return true;
}

// Words a title must not open with: it is an instruction ("Grasp ...", "Look ..."), not a description.
bool imperative(std::string_view title) {
  static const std::set<std::string, std::less<>> not_verbs = {"A",    "An", "The", "When", "If",  "It",
                                                               "This", "On", "In",  "For",  "Why", "How"};
  const auto space = title.find(' ');
  const std::string_view first = title.substr(0, space);
  return !first.empty() && std::isupper(static_cast<unsigned char>(first.front())) && !not_verbs.contains(first);
}

class Parser {
 public:
  Parser(std::string_view text, const std::filesystem::path& path) : text_(text), file_(path.string()) {}

  std::vector<std::string> problems;
  Lesson lesson;

  void run(std::string_view stem) {
    std::vector<std::string_view> lines;
    for (std::size_t start = 0; start <= text_.size();) {
      const auto end = text_.find('\n', start);
      std::string_view line = text_.substr(start, end == std::string_view::npos ? std::string_view::npos : end - start);
      if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
      lines.push_back(line);
      if (end == std::string_view::npos) break;
      start = end + 1;
    }
    if (lines.empty() || lines.front() != "+++") {
      add(1, "front matter", "the file must open with a line \"+++\" (TOML front matter)");
      return;
    }
    std::size_t close = 1;
    while (close < lines.size() && lines[close] != "+++") ++close;
    if (close == lines.size()) {
      add(1, "front matter", "no closing \"+++\" line");
      return;
    }
    std::string front;
    for (std::size_t i = 1; i < close; ++i) (front += lines[i]) += '\n';
    front_matter(front, stem);
    body(lines, close + 1);
  }

 private:
  void add(std::size_t line, std::string_view field, std::string_view what) {
    problems.push_back(fmt::format("{}:{}: {}: {}", file_, line, field, what));
  }
  // A line of the front matter (the file's line 2 is its first).
  static std::size_t line_of(const toml::node& n) { return static_cast<std::size_t>(n.source().begin.line) + 1; }

  std::string text_field(const toml::table& t, std::string_view key, bool required) {
    const toml::node* n = t.get(key);
    if (n == nullptr) {
      if (required) add(1, key, "missing");
      return {};
    }
    if (!n->is_string()) {
      add(line_of(*n), key, "must be a string");
      return {};
    }
    std::string value = trim(n->as_string()->get());
    if (required && value.empty()) add(line_of(*n), key, "is empty");
    return value;
  }
  std::vector<std::string> list_field(const toml::table& t, std::string_view key) {
    std::vector<std::string> out;
    const toml::node* n = t.get(key);
    if (n == nullptr) {
      add(1, key, "missing");
      return out;
    }
    const toml::array* array = n->as_array();
    if (array == nullptr) {
      add(line_of(*n), key, "must be an array of strings");
      return out;
    }
    for (const auto& item : *array) {
      if (!item.is_string()) {
        add(line_of(item), key, "must be an array of strings");
        continue;
      }
      out.push_back(trim(item.as_string()->get()));
    }
    return out;
  }
  template <class E>
  E enum_field(const toml::table& t, std::string_view key, std::optional<E> default_value) {
    const toml::node* n = t.get(key);
    if (n == nullptr) {
      if (!default_value) add(1, key, fmt::format("missing (one of {})", choices_text<E>()));
      return default_value.value_or(E{});
    }
    const auto* s = n->as_string();
    const auto value = s == nullptr ? std::nullopt : from_string<E>(s->get());
    if (!value) add(line_of(*n), key, fmt::format("must be one of {}", choices_text<E>()));
    return value.value_or(E{});
  }

  void front_matter(const std::string& front, std::string_view stem) {
    toml::table t;
    try {
      t = toml::parse(front, file_);
    } catch (const toml::parse_error& e) {
      add(static_cast<std::size_t>(e.source().begin.line) + 1, "front matter", e.description());
      return;
    }
    static const std::set<std::string, std::less<>> known = {
        "id", "kind", "title", "applies_when", "keywords", "evidence", "confidence", "related", "scope", "choice"};
    for (const auto& [key, node] : t)
      if (!known.contains(key.str())) add(line_of(node), key.str(), "unknown field");
    Lesson& l = lesson;
    l.id = text_field(t, "id", true);
    if (!l.id.empty() && !is_slug(l.id))
      add(line_of(*t.get("id")), "id", "must be lower-case words and digits joined by '-'");
    else if (!l.id.empty() && l.id != stem)
      add(line_of(*t.get("id")), "id", fmt::format("\"{}\" is not the file's name \"{}\"", l.id, stem));
    l.kind = enum_field<LessonKind>(t, "kind", std::nullopt);
    l.title = text_field(t, "title", true);
    if (!l.title.empty()) {
      const std::size_t line = line_of(*t.get("title"));
      if (!imperative(l.title)) add(line, "title", "must be imperative, opening with a verb (\"Grasp ...\")");
      if (l.title.size() > 90) add(line, "title", "is longer than 90 characters");
      if (l.title.back() == '.') add(line, "title", "must not end with a full stop");
    }
    l.applies_when = text_field(t, "applies_when", true);
    l.keywords = list_field(t, "keywords");
    if (const toml::node* n = t.get("keywords"); n != nullptr && n->is_array()) {
      const std::size_t line = line_of(*n);
      if (l.keywords.size() < 5 || l.keywords.size() > 12)
        add(line, "keywords", fmt::format("needs 5 to 12 symptom keywords, has {}", l.keywords.size()));
      std::set<std::string> seen;
      for (const auto& k : l.keywords) {
        if (k.empty() ||
            std::any_of(k.begin(), k.end(), [](char c) { return std::isupper(static_cast<unsigned char>(c)); }))
          add(line, "keywords", fmt::format("\"{}\" must be non-empty and lower case", k));
        if (!seen.insert(k).second) add(line, "keywords", fmt::format("\"{}\" is listed twice", k));
      }
    }
    evidence(t);
    l.confidence = enum_field<Confidence>(t, "confidence", std::nullopt);
    // The ladder holds for every lesson: a confidence its evidence does not reach is refused.
    if (const toml::node* n = t.get("confidence");
        n != nullptr && !lesson.evidence.empty() && l.confidence > confidence_from(lesson.evidence))
      add(line_of(*n), "confidence",
          fmt::format("\"{}\" claims more than the evidence shows (\"{}\"; verified needs 3 episodes over 2 tasks, "
                      "probable 2 episodes)",
                      to_string(l.confidence), to_string(confidence_from(lesson.evidence))));
    l.related = list_field(t, "related");
    for (const auto& r : l.related)
      if (!is_slug(r)) add(line_of(*t.get("related")), "related", fmt::format("\"{}\" is not a lesson id", r));
    l.scope = enum_field<Scope>(t, "scope", Scope::any);
    l.choice = text_field(t, "choice", false);
    if (!l.choice.empty() && !is_choice(l.choice))
      add(line_of(*t.get("choice")), "choice",
          "must be a dotted name such as \"look.right-camera-first\" (\"!\" to avoid it)");
  }

  void evidence(const toml::table& t) {
    const toml::node* n = t.get("evidence");
    if (n == nullptr) {
      add(1, "evidence", "missing (at least one {episode = \"TASK:SEED:EPISODE\", attempt = \"...\"})");
      return;
    }
    const toml::array* array = n->as_array();
    if (array == nullptr || array->empty()) {
      add(line_of(*n), "evidence", "must list at least one {episode = \"TASK:SEED:EPISODE\", attempt = \"...\"}");
      return;
    }
    for (const auto& item : *array) {
      const toml::table* e = item.as_table();
      const std::size_t line = line_of(item);
      if (e == nullptr) {
        add(line, "evidence", "each entry is a table {episode = \"TASK:SEED:EPISODE\", attempt = \"...\"}");
        continue;
      }
      Evidence ev;
      for (const auto& [key, value] : *e) {
        if (key.str() != "episode" && key.str() != "attempt")
          add(line, "evidence", fmt::format("unknown key {}", key.str()));
        if (!value.is_string()) add(line, "evidence", fmt::format("{} must be a string", key.str()));
      }
      ev.episode =
          trim(e->get("episode") && e->get("episode")->is_string() ? e->get("episode")->as_string()->get() : "");
      ev.attempt =
          trim(e->get("attempt") && e->get("attempt")->is_string() ? e->get("attempt")->as_string()->get() : "");
      if (ev.attempt.empty()) add(line, "evidence", "attempt is missing or empty");
      if (auto parsed = eval::parse_episode_set(ev.episode, "episode"); !parsed || parsed->size() != 1)
        add(line, "evidence", fmt::format("episode \"{}\" is not TASK:SEED:EPISODE", ev.episode));
      lesson.evidence.push_back(std::move(ev));
    }
  }

  void body(const std::vector<std::string_view>& lines, std::size_t first) {
    static constexpr std::array<std::string_view, 3> sections = {"Why", "How to apply", "Falsify"};
    std::string* target = &lesson.conclusion;
    std::size_t conclusion_line = first + 1, next_section = 0;
    std::vector<std::size_t> section_lines;
    for (std::size_t i = first; i < lines.size(); ++i) {
      const std::string_view line = lines[i];
      if (line.starts_with("#")) {
        const auto text_at = line.find_first_not_of('#');  // (a line of '#' only has none)
        const std::string heading = trim(text_at == std::string_view::npos ? std::string_view() : line.substr(text_at));
        if (!line.starts_with("## ") || next_section >= sections.size() || heading != sections[next_section]) {
          add(i + 1, "body",
              next_section < sections.size()
                  ? fmt::format("expected the heading \"## {}\", got \"{}\"", sections[next_section], trim(line))
                  : fmt::format("unexpected heading \"{}\" after \"## Falsify\"", trim(line)));
          return;
        }
        target = next_section == 0 ? &lesson.why : next_section == 1 ? &lesson.how_to_apply : &lesson.falsify;
        section_lines.push_back(i + 1);
        ++next_section;
        continue;
      }
      if (target == &lesson.conclusion && lesson.conclusion.empty() && trim(line).empty()) continue;
      if (target == &lesson.conclusion && lesson.conclusion.empty()) conclusion_line = i + 1;
      (*target += line) += '\n';
    }
    lesson.conclusion = trim(lesson.conclusion);
    for (auto& c : lesson.conclusion)
      if (c == '\n') c = ' ';
    if (lesson.conclusion.empty())
      add(conclusion_line, "conclusion", "missing: one sentence after the front matter");
    else if (!one_sentence(lesson.conclusion))
      add(conclusion_line, "conclusion", "must be one sentence ending with a full stop");
    if (next_section < sections.size())
      add(lines.size(), "body", fmt::format("missing the section \"## {}\"", sections[next_section]));
    std::string* parts[] = {&lesson.why, &lesson.how_to_apply, &lesson.falsify};
    for (std::size_t s = 0; s < section_lines.size(); ++s) {
      *parts[s] = trim(*parts[s]);
      if (parts[s]->empty()) add(section_lines[s], "body", fmt::format("the section \"## {}\" is empty", sections[s]));
    }
  }

  std::string_view text_;
  std::string file_;
};

std::string quoted_list(const std::vector<std::string>& items) {
  std::string out = "[";
  for (std::size_t i = 0; i < items.size(); ++i) out += (i == 0 ? "" : ", ") + toml_quoted(items[i]);
  return out + "]";
}

}  // namespace

std::vector<std::string> validate_lesson(std::string_view text, const std::filesystem::path& path) {
  Parser p(text, path);
  p.run(path.stem().string());
  return std::move(p.problems);
}

result<Lesson> parse_lesson(std::string_view text, const std::filesystem::path& path) {
  Parser p(text, path);
  p.run(path.stem().string());
  if (p.problems.empty()) return std::move(p.lesson);
  std::string message = p.problems.front();
  for (std::size_t i = 1; i < p.problems.size(); ++i) message += "\n" + p.problems[i];
  return fail(errc::invalid_input, std::move(message));
}

std::string format_lesson(const Lesson& l) {
  std::string out = "+++\n";
  out += fmt::format("id = {}\nkind = {}\ntitle = {}\napplies_when = {}\n", toml_quoted(l.id),
                     toml_quoted(to_string(l.kind)), toml_quoted(l.title), toml_quoted(l.applies_when));
  out += "keywords = " + quoted_list(l.keywords) + "\n";
  out += "confidence = " + toml_quoted(to_string(l.confidence)) + "\n";
  out += "related = " + quoted_list(l.related) + "\n";
  if (l.scope != Scope::any) out += "scope = " + toml_quoted(to_string(l.scope)) + "\n";
  if (!l.choice.empty()) out += "choice = " + toml_quoted(l.choice) + "\n";
  out += "evidence = [\n";
  for (const auto& e : l.evidence)
    out += fmt::format("  {{ episode = {}, attempt = {} }},\n", toml_quoted(e.episode), toml_quoted(e.attempt));
  out += "]\n+++\n\n";
  out += l.conclusion + "\n\n## Why\n\n" + l.why + "\n\n## How to apply\n\n" + l.how_to_apply + "\n\n## Falsify\n\n" +
         l.falsify + "\n";
  return out;
}

std::vector<std::string> unresolved_related(const std::vector<Lesson>& lessons, const std::filesystem::path& dir) {
  std::set<std::string> ids;
  for (const auto& l : lessons) ids.insert(l.id);
  std::vector<std::string> problems;
  for (const auto& l : lessons)
    for (const auto& r : l.related)
      if (!ids.contains(r))
        problems.push_back(
            fmt::format("{}: related: \"{}\" names no lesson of the library", (dir / (l.id + ".md")).string(), r));
  return problems;
}

LoadReport load_library(const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  LoadReport report;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    report.problems.push_back(fmt::format("{}: not a directory of lessons", dir.string()));
    return report;
  }
  std::vector<fs::path> files;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    // Regular files only, a symbolic link not followed (a lesson is a file of the library, not a pointer out).
    std::error_code status_ec;
    const auto status = it->symlink_status(status_ec);
    if (!status_ec && fs::is_regular_file(status) && it->path().extension() == ".md") files.push_back(it->path());
  }
  if (ec) report.problems.push_back(fmt::format("{}: cannot list it: {}", dir.string(), ec.message()));
  std::sort(files.begin(), files.end());
  std::uint64_t digest = fnv1a("");
  for (const auto& file : files) {
    auto text = io::read_text(file.string(), 1u << 20);  // a lesson is a page, not a megabyte
    if (!text) {
      report.problems.push_back(text.error().message);
      continue;
    }
    digest = fnv1a(fmt::format("{:016x}{}\n{}", digest, file.filename().string(), *text));
    Parser p(*text, file);
    p.run(file.stem().string());
    if (!p.problems.empty()) {
      report.problems.insert(report.problems.end(), p.problems.begin(), p.problems.end());
      continue;
    }
    report.library.lessons.push_back(std::move(p.lesson));
  }
  report.related_problems = unresolved_related(report.library.lessons, dir);
  if (!files.empty()) report.library.digest = fmt::format("{:016x}", digest);
  return report;
}

result<Library> read_library(const std::filesystem::path& dir) {
  LoadReport report = load_library(dir);
  if (report.problems.empty() && report.related_problems.empty()) return std::move(report.library);
  std::string message = fmt::format("the lessons in {} are invalid:", dir.string());
  for (const auto& p : report.problems) message += "\n  " + p;
  for (const auto& p : report.related_problems) message += "\n  " + p;
  return fail(errc::invalid_input, std::move(message));
}

Confidence confidence_from(const std::vector<Evidence>& evidence) {
  std::set<std::string> episodes, tasks;
  for (const auto& e : evidence)  // by the episode's canonical name: "T:01:0" and "T:1:0" are one episode
    if (auto id = eval::parse_episode_set(e.episode, "evidence"); id && id->size() == 1) {
      episodes.insert(id->front().name());
      tasks.insert(id->front().task);
    }
  if (episodes.size() >= 3 && tasks.size() >= 2) return Confidence::verified;
  if (episodes.size() >= 2) return Confidence::probable;
  return Confidence::single_shot;
}

}  // namespace spotter::lessons
