// The learning mode's trials and drafts, and the merge and publication of lessons.
#include "spotter/eval/learning.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <filesystem>
#include <map>
#include <set>

#include "spotter/backends/heuristic/judge_choices.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/lesson.hpp"
#include "spotter/lessons/retrieval.hpp"
#include "vlm_learning.hpp"

namespace spotter::eval {
namespace fs = std::filesystem;
using lessons::Lesson;

std::string builtin_instruction(const std::string& task) {
  auto spec = sim::find_task(task);
  return spec ? spec->instruction : std::string();
}

result<SetPurpose> set_purpose(const std::string& name) {
  if (name == "builtin:tabletop-full" || name == "builtin:tabletop-quick") return SetPurpose::evaluation;
  if (name == "builtin:tabletop-learning") return SetPurpose::learning;
  if (name.rfind("builtin:", 0) == 0)
    return fail(errc::invalid_input, fmt::format("unknown built-in set \"{}\"", name));
  auto text = io::read_text(name, 16u << 20);
  if (!text) return unexpected{text.error()};
  std::string_view rest = *text;
  while (!rest.empty()) {
    std::string_view line = detail::take_line(rest);
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.remove_suffix(1);
    if (line == "# purpose: learning") return SetPurpose::learning;
    if (line == "# purpose: evaluation") return SetPurpose::evaluation;
  }
  return SetPurpose::unspecified;
}

result<void> check_learning_set(const EvalConfig& config, const std::string& name, const std::vector<EpisodeId>& set,
                                const std::vector<std::string>& evaluation_sets) {
  auto purpose = set_purpose(name);
  if (!purpose) return unexpected{purpose.error()};
  if (*purpose != SetPurpose::learning)
    return fail(errc::invalid_input,
                fmt::format("{} is not a learning set: learning resets the simulator and retries, which an evaluation "
                            "must never see; use builtin:tabletop-learning or a file with the line "
                            "\"# purpose: learning\"",
                            name));
  std::vector<std::string> guarded = {"builtin:tabletop-full"};  // (the quick set is its first two per task)
  for (const auto& s : evaluation_sets) guarded.push_back(s);
  // The config's own set, unless it is a learning set itself.
  if (auto own = set_purpose(config.run.set);
      config.run.set != name && (!own || *own != SetPurpose::learning) &&
      std::find(guarded.begin(), guarded.end(), config.run.set) == guarded.end())
    guarded.push_back(config.run.set);
  for (const auto& evaluation : guarded) {
    auto episodes = load_set(config, evaluation);
    if (!episodes) return unexpected{episodes.error()};
    std::map<std::pair<std::string, std::uint64_t>, std::string> seeds;  // (task, environment seed) -> episode
    for (const auto& e : *episodes)
      seeds.emplace(std::pair{e.task, sim::environment_seed(e.seed, e.episode)}, e.name());
    for (const auto& e : set)
      if (const auto clash = seeds.find({e.task, sim::environment_seed(e.seed, e.episode)}); clash != seeds.end())
        return fail(errc::invalid_input,
                    fmt::format("{}: {} has the scene (environment seed {}) of the evaluation episode {} of {}; "
                                "learning must never touch an evaluation seed",
                                name, e.name(), clash->first.second, clash->second, evaluation));
  }
  return ok();
}

namespace {

// Every trial: each choice flipped from the judge's default.
std::vector<std::string> trials() {
  std::vector<std::string> out;
  for (const auto& name : heuristic::JudgeChoices::names())  // one already on by default is tried off
    out.push_back(heuristic::JudgeChoices::on_by_default(name) ? "!" + name : name);
  return out;
}

// The instruction's object: the word after its first colour word ("the blue can" -> "can").
std::string object_of(std::string_view instruction) {
  static const std::set<std::string> colours = {"red",   "green",  "blue",   "yellow", "white",
                                                "black", "orange", "purple", "pink",   "brown"};
  const auto words = lessons::words_of(instruction);
  for (std::size_t i = 0; i + 1 < words.size(); ++i)
    if (colours.contains(words[i])) return words[i + 1];
  return "";
}

struct ChoiceText {
  std::string_view trial;
  lessons::LessonKind kind;
  std::string_view prefer, avoid;  // imperative titles, {} = the object
  std::string_view how_prefer, how_avoid;
};
const std::vector<ChoiceText>& choice_texts() {
  using K = lessons::LessonKind;
  static const std::vector<ChoiceText> t = {
      {"look.right-camera-first", K::perception, "Look for the {} in the right camera first",
       "Look for the {} in the left camera first",
       "Take the repair's target pixel from the right camera's latest image; use the left one only when the right "
       "one does not show it.",
       "Take the repair's target pixel from the left camera's latest image; use the right one only when the left one "
       "does not show it."},
      {"grasp.aim-at-centre", K::perception, "Aim at the middle of the {}'s region in a side view",
       "Aim just below the top of the {}'s region in a side view",
       "Back-project the centre of the object's colour region, not a pixel near its top edge.",
       "Back-project a pixel just below the top edge of the object's colour region, where depth meets its top."},
      {"grasp.turn-wrist-first", K::primitive, "Turn the fingers before the first regrasp of the {}",
       "Approach the {} straight before turning the fingers",
       "Add a rotate_wrist of about 0.3 rad before the first approach; keep the straight approach for a second try.",
       "Approach straight from above first; turn the fingers only after that kind of repair failed."},
      {"!grasp.wrist-camera-aim", K::perception, "Go straight down onto the {} without the wrist camera's aim",
       "Aim the last move down onto the {} with the wrist camera",
       "From the approach point go straight down; do not re-aim with the wrist camera's pixel.",
       "Stop above the object, find it in the wrist camera, and aim the move down at that pixel."},
      {"repair.give-up-after-failed-expectation", K::strategy, "Give up on the {} after one failed kind of repair",
       "Try another kind of repair on the {} after a failed one",
       "After a repair whose expectation failed, give up and let the policy go on.",
       "After a repair whose expectation failed, repair again with another kind (turned fingers), not a new offset."},
  };
  return t;
}

Lesson draft(const ChoiceText& text, const ChoiceTally& tally, bool prefer, const std::string& instruction,
             const std::string& set_name) {
  const std::string object = object_of(instruction);
  Lesson l;
  l.kind = text.kind;
  l.title = fmt::format(fmt::runtime(prefer ? text.prefer : text.avoid), object);
  l.choice = prefer ? tally.choice : (tally.choice.starts_with('!') ? tally.choice.substr(1) : "!" + tally.choice);
  l.id = lessons::id_from_title(l.title);
  l.applies_when = fmt::format("A repair of the {} after a missed grasp, a drop or the wrong object taken.", object);
  l.keywords = {object, "closed on nothing", "missed grasp", "let go", "in the air", "wrong object"};
  if (object == "handle") l.keywords = {"handle", "closed on nothing", "missed handle", "let go", "pull"};
  const auto& shown = prefer ? tally.rescued : tally.lost;
  for (const auto& episode : shown)
    l.evidence.push_back(
        {episode, fmt::format("{}: {} with the judge's defaults, {} with {}", set_name, prefer ? "failed" : "succeeded",
                              prefer ? "succeeded" : "failed", tally.choice)});
  l.confidence = lessons::confidence_from(l.evidence);
  l.scope = lessons::scope_for(instruction);
  l.conclusion = fmt::format("On the {}, {} rescued {} learning episodes and lost {} against the judge's defaults.",
                             object, tally.choice, tally.rescued.size(), tally.lost.size());
  if (!prefer)
    l.conclusion = fmt::format("On the {}, {} lost {} learning episodes and rescued {} against the judge's defaults.",
                               object, tally.choice, tally.lost.size(), tally.rescued.size());
  std::string listed;
  for (const auto& e : tally.rescued) listed += (listed.empty() ? "" : ", ") + e;
  std::string lost;
  for (const auto& e : tally.lost) lost += (lost.empty() ? "" : ", ") + e;
  l.why = fmt::format(
      "Each episode of {} ran from the same reset with the judge's defaults and again with {} (a learning run; an "
      "evaluation never resets). Rescued: {}. Lost: {}.",
      set_name, tally.choice, listed.empty() ? "none" : listed, lost.empty() ? "none" : lost);
  l.how_to_apply = std::string(prefer ? text.how_prefer : text.how_avoid);
  l.falsify = fmt::format(
      "On other learning episodes with the {}, run both ways; if this way rescues no more episodes than it loses, "
      "the lesson is wrong.",
      object);
  return l;
}

}  // namespace

result<Trial> run_trial(const EvalConfig& c, const std::vector<EpisodeId>& set, const LearnOptions& options,
                        const std::string& name) {
  RunOptions run;
  run.set_name = options.set;
  run.stop = options.stop;
  run.cancel = options.cancel;
  run.progress = options.progress;
  EvalConfig trial_config = c;
  Trial t;
  trial_config.run.out = t.dir = (fs::path(options.out) / "trials" / name).string();
  auto ran = run_evaluation(trial_config, set, run);
  if (!ran) return unexpected{ran.error()};
  if (ran->failure) return unexpected{*ran->failure};
  t.infra = ran->infra_failures;
  if (ran->interrupted) return t;
  auto lines = read_results(ran->results_path);
  if (!lines) return unexpected{lines.error()};
  t.file = std::move(*lines);
  return t;
}

result<LearnReport> learn(const EvalConfig& config, const LearnOptions& options) {
  if (!config.supervisor.choices.empty())
    return fail(errc::invalid_input, "spotter learn sets supervisor.choices itself; remove them from the config");
  for (const auto& trial : trials())
    if (std::none_of(choice_texts().begin(), choice_texts().end(),
                     [&](const ChoiceText& t) { return t.trial == trial; }))
      return fail(errc::adapter_failure, "no lesson text for the judge's trial " + trial + " (learning.cpp)");
  auto set = load_set(config, options.set);
  if (!set) return unexpected{set.error()};
  if (auto guarded = check_learning_set(config, options.set, *set, options.evaluation_sets); !guarded)
    return unexpected{guarded.error()};
  if (config.supervisor.kind == SupervisorKind::vlm) return learn_with_vlm_judge(config, options, *set);
  LearnReport report;
  std::vector<std::string> names = {"default"};
  for (const auto& t : trials()) names.push_back(t);
  std::map<std::string, std::map<std::string, bool>> success;  // trial -> episode -> success
  for (const auto& trial : names) {
    EvalConfig c = config;
    // The defaults' trial runs the policy alone too: its results are what `spotter examples build` mines.
    c.run.arms = trial == "default" ? std::vector<Arm>{Arm::alone, Arm::spotter} : std::vector<Arm>{Arm::spotter};
    c.run.set = options.set;
    c.supervisor.lessons.clear();  // each choice against the bare defaults
    c.supervisor.library.reset();
    if (trial != "default") c.supervisor.choices = {trial};
    const std::string dir =
        (trial.starts_with('!') ? "not-" : "") + lessons::id_from_title(trial);  // "!a.b" -> not-a-b
    auto ran = run_trial(c, *set, options, dir);
    if (!ran) return unexpected{ran.error()};
    if (!ran->file) {
      report.interrupted = true;
      return report;
    }
    for (const auto& line : ran->file->lines)
      if (line.arm == Arm::spotter) success[trial][line.id().name()] = line.success;
  }
  const fs::path inbox = fs::path(options.out) / "inbox";
  std::error_code ec;
  fs::create_directories(inbox, ec);
  if (ec) return fail(errc::adapter_failure, fmt::format("cannot make {}: {}", inbox.string(), ec.message()));
  // Tallies per task for the report; drafts per object, over every task that handles it (so that a lesson can
  // climb the ladder across tasks). A task of two families (the bimanual one) is left out of the drafts: which
  // arm's object a choice helped is not known.
  for (const auto& text : choice_texts()) {
    std::map<std::string, ChoiceTally> by_task, by_object;
    for (const auto& e : *set) {
      ChoiceTally& t = by_task[e.task];
      t.choice = std::string(text.trial);
      t.task = e.task;
      // An episode without a line in both trials (none is expected: every trial ran the whole set) counts for nothing.
      const auto& defaults = success["default"];
      const auto& tried = success[t.choice];
      const auto b = defaults.find(e.name()), a = tried.find(e.name());
      if (b == defaults.end() || a == tried.end()) continue;
      const bool before = b->second, after = a->second;
      if (!before && after) t.rescued.push_back(e.name());
      if (before && !after) t.lost.push_back(e.name());
    }
    for (auto& [task, tally] : by_task) {
      report.tallies.push_back(tally);
      const auto families = lessons::families_of(builtin_instruction(task));
      const std::string object = object_of(builtin_instruction(task));
      if (object.empty() || (families.pick_and_place && families.mechanism)) continue;
      ChoiceTally& o = by_object[object];
      o.choice = tally.choice;
      o.task = o.task.empty() ? task : o.task;  // the instruction the draft's scope is taken from
      o.rescued.insert(o.rescued.end(), tally.rescued.begin(), tally.rescued.end());
      o.lost.insert(o.lost.end(), tally.lost.begin(), tally.lost.end());
    }
    for (auto& [object, tally] : by_object) {
      if (tally.rescued.size() == tally.lost.size()) continue;
      const Lesson l =
          draft(text, tally, tally.rescued.size() > tally.lost.size(), builtin_instruction(tally.task), options.set);
      const fs::path path = inbox / (l.id + ".md");
      if (auto written = write_file_atomically(path.string(), lessons::format_lesson(l)); !written)
        return unexpected{written.error()};
      report.drafts.push_back(path.string());
    }
  }
  return report;
}

namespace {

bool undo_each_other(const std::string& a, const std::string& b) { return a == "!" + b || b == "!" + a; }

result<void> move_into(const fs::path& file, const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!ec) fs::rename(file, dir / file.filename(), ec);
  if (ec)
    return fail(errc::adapter_failure,
                fmt::format("cannot move {} into {}: {}", file.string(), dir.string(), ec.message()));
  return ok();
}

}  // namespace

result<MergeReport> merge_lessons(const std::string& inbox, const std::string& library) {
  MergeReport report;
  lessons::LoadReport drafts = lessons::load_library(inbox);
  // (A related id may name a published lesson: only the files' own problems count here.)
  report.problems = drafts.problems;
  lessons::Library published;
  if (std::error_code ec; fs::is_directory(library, ec)) {
    auto read = lessons::read_library(library);
    if (!read) return unexpected{read.error()};
    published = std::move(*read);
  }
  std::map<std::string, std::vector<Lesson>> by_id;
  for (const auto& d : drafts.library.lessons) by_id[d.id].push_back(d);
  std::set<std::string> conflicted;
  std::map<std::string, std::string> why;
  for (const auto& [id, group] : by_id) {
    const Lesson* before = published.find(id);
    for (const auto& d : group)
      if (d.choice != group.front().choice || d.kind != group.front().kind ||
          (before && (before->choice != d.choice || before->kind != d.kind))) {
        conflicted.insert(id);
        why[id] = "drafts of one id that make different choices or are of different kinds";
      }
  }
  // Choices that undo each other under the same conditions: the drafts of both sides go aside.
  for (const auto& [id, group] : by_id)
    for (const auto& [other, other_group] : by_id)
      if (id < other && !group.front().choice.empty() &&
          undo_each_other(group.front().choice, other_group.front().choice) &&
          group.front().applies_when == other_group.front().applies_when) {
        conflicted.insert(id);
        conflicted.insert(other);
        why[id] = why[other] = fmt::format("{} and {} make opposite choices in the same situation", id, other);
      }
  for (const auto& [id, group] : by_id)
    for (const auto& p : published.lessons)
      if (p.id != id && !p.choice.empty() && undo_each_other(p.choice, group.front().choice) &&
          p.applies_when == group.front().applies_when) {
        conflicted.insert(id);
        why[id] = fmt::format("it undoes the published lesson {}", p.id);
      }
  const fs::path in(inbox);
  for (const auto& [id, group] : by_id) {
    if (conflicted.contains(id)) {
      if (auto moved = move_into(in / (id + ".md"), in / "conflicts"); !moved) return unexpected{moved.error()};
      report.conflicts.push_back(fmt::format("{}: {}", id, why[id]));
      continue;
    }
    // The lesson already in review (an earlier merge not yet published), else the published one, else the draft;
    // with every draft's evidence, keywords and related ids joined.
    const fs::path out = in / "review" / (id + ".md");
    Lesson merged = published.find(id) ? *published.find(id) : group.front();
    if (std::error_code ec; fs::exists(out, ec)) {
      auto text = io::read_text(out.string(), 1u << 20);
      auto earlier = text ? lessons::parse_lesson(*text, out) : unexpected{text.error()};
      if (!earlier) return unexpected{earlier.error()};
      merged = std::move(*earlier);
    }
    for (const auto& d : group) {
      for (const auto& e : d.evidence)
        if (std::find(merged.evidence.begin(), merged.evidence.end(), e) == merged.evidence.end())
          merged.evidence.push_back(e);
      for (const auto& k : d.keywords)
        if (merged.keywords.size() < 12 &&
            std::find(merged.keywords.begin(), merged.keywords.end(), k) == merged.keywords.end())
          merged.keywords.push_back(k);
      for (const auto& r : d.related)
        if (std::find(merged.related.begin(), merged.related.end(), r) == merged.related.end())
          merged.related.push_back(r);
    }
    merged.confidence = std::max(merged.confidence, lessons::confidence_from(merged.evidence));
    std::error_code ec;
    fs::create_directories(out.parent_path(), ec);
    if (auto written = write_file_atomically(out.string(), lessons::format_lesson(merged)); !written)
      return unexpected{written.error()};
    if (auto moved = move_into(in / (id + ".md"), in / "merged"); !moved) return unexpected{moved.error()};
    report.merged.push_back(out.string());
  }
  return report;
}

result<std::vector<std::string>> publish_lessons(const std::string& review, const std::string& library) {
  auto read = lessons::load_library(review);
  // The library it would make, checked whole before a file is written: every file valid, every related id known.
  std::vector<std::string> problems = read.problems;
  std::vector<Lesson> after;
  if (std::error_code ec; fs::is_directory(library, ec)) {
    auto current = lessons::load_library(library);
    problems.insert(problems.end(), current.problems.begin(), current.problems.end());
    for (auto& l : current.library.lessons)
      if (read.library.find(l.id) == nullptr) after.push_back(std::move(l));
  }
  after.insert(after.end(), read.library.lessons.begin(), read.library.lessons.end());
  for (const auto& p : lessons::unresolved_related(after, library)) problems.push_back(p);
  if (!problems.empty()) {
    std::string message = fmt::format("nothing was published from {}:", review);
    for (const auto& p : problems) message += "\n  " + p;
    return fail(errc::invalid_input, message);
  }
  std::error_code ec;
  fs::create_directories(library, ec);
  if (ec) return fail(errc::adapter_failure, fmt::format("cannot make {}: {}", library, ec.message()));
  std::vector<std::string> published;
  for (const auto& l : read.library.lessons) {
    const fs::path from = fs::path(review) / (l.id + ".md"), to = fs::path(library) / (l.id + ".md");
    if (auto written = write_file_atomically(to.string(), lessons::format_lesson(l)); !written)
      return unexpected{written.error()};
    fs::remove(from, ec);
    published.push_back(to.string());
  }
  // The library as a whole must hold: every related id names one of its lessons.
  if (auto whole = lessons::read_library(library); !whole) return unexpected{whole.error()};
  return published;
}

}  // namespace spotter::eval
