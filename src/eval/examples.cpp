// The example bank on disk: exemplar folders read through toml++ (the front matter) and built from a learning run's
// result lines, traces and the montages the run kept.
#include "spotter/eval/examples.hpp"

#include <fmt/format.h>

#include <toml++/toml.h>
#include <algorithm>
#include <map>
#include <set>

#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/learning.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/trace_file.hpp"
#include "spotter/io/read_file.hpp"
#include "toml_text.hpp"

namespace spotter::eval {
namespace fs = std::filesystem;
using detail::toml_quoted;
using lessons::Exemplar;

namespace {}  // namespace

std::string format_exemplar(const Exemplar& e) {
  std::string out = "+++\n";
  out += fmt::format(
      "id = {}\nepisode = {}\ntask = {}\ninstruction = {}\npolicy = {}\nfamily = {}\nkind = {}\nscore = {:.3f}\n"
      "approved = {}\napproved_by = {}\nimages = [\n",
      toml_quoted(e.id), toml_quoted(e.episode), toml_quoted(e.task), toml_quoted(e.instruction), toml_quoted(e.policy),
      toml_quoted(to_string(e.family)), toml_quoted(to_string(e.kind)), e.score, e.approved ? "true" : "false",
      toml_quoted(e.approved_by));
  for (const auto& image : e.images)
    out += fmt::format("  {{ file = {}, caption = {} }},\n", toml_quoted(image.file), toml_quoted(image.caption));
  out += "]\n+++\n\n" + e.narrative + "\n";
  return out;
}

result<Exemplar> read_exemplar(const fs::path& folder) {
  const fs::path file = folder / "exemplar.md";
  auto text = io::read_text(file.string(), 1u << 20);
  if (!text) return unexpected{text.error()};
  for (auto at = text->find("\r\n"); at != std::string::npos; at = text->find("\r\n", at)) text->erase(at, 1);
  std::vector<std::string> problems;
  const auto add = [&](std::size_t line, std::string_view field, const std::string& what) {
    problems.push_back(fmt::format("{}:{}: {}: {}", file.string(), line, field, what));
  };
  Exemplar e;
  const std::string_view all = *text;
  if (!all.starts_with("+++\n"))
    return fail(errc::invalid_input, file.string() +
                                         ":1: front matter: the file must open "
                                         "with a line \"+++\"");
  const auto close = all.find("\n+++\n", 3);
  if (close == std::string_view::npos)
    return fail(errc::invalid_input, file.string() + ":1: front matter: no closing \"+++\" line");
  toml::table t;
  try {
    t = toml::parse(all.substr(4, close - 3), file.string());
  } catch (const toml::parse_error& err) {
    return fail(errc::invalid_input,
                fmt::format("{}:{}: front matter: {}", file.string(), err.source().begin.line + 1, err.description()));
  }
  const auto line_of = [](const toml::node& n) { return static_cast<std::size_t>(n.source().begin.line) + 1; };
  static const std::set<std::string, std::less<>> known = {
      "id", "episode", "task", "instruction", "policy", "family", "kind", "score", "approved", "approved_by", "images"};
  for (const auto& [key, node] : t)
    if (!known.contains(key.str())) add(line_of(node), key.str(), "unknown field");
  const auto text_of = [&](std::string_view key, bool required) {
    const toml::node* n = t.get(key);
    if (n == nullptr || !n->is_string()) {
      if (required || n != nullptr) add(n ? line_of(*n) : 1, key, n ? "must be a string" : "missing");
      return std::string();
    }
    return n->as_string()->get();
  };
  e.id = text_of("id", true);
  if (!e.id.empty() && e.id != folder.filename().string())
    add(line_of(*t.get("id")), "id",
        fmt::format("\"{}\" is not the folder's name \"{}\"", e.id, folder.filename().string()));
  e.episode = text_of("episode", true);
  if (auto parsed = parse_episode_set(e.episode, "episode"); !e.episode.empty() && (!parsed || parsed->size() != 1))
    add(line_of(*t.get("episode")), "episode", fmt::format("\"{}\" is not TASK:SEED:EPISODE", e.episode));
  e.task = text_of("task", true);
  e.instruction = text_of("instruction", true);
  e.policy = text_of("policy", true);
  const auto family = spotter::from_string<lessons::TaskFamily>(text_of("family", true));
  if (!family && t.get("family"))
    add(line_of(*t.get("family")), "family", "must be one of " + choices_text<lessons::TaskFamily>());
  e.family = family.value_or(lessons::TaskFamily::pick_and_place);
  const auto kind = spotter::from_string<lessons::ExemplarKind>(text_of("kind", true));
  if (!kind && t.get("kind"))
    add(line_of(*t.get("kind")), "kind", "must be one of " + choices_text<lessons::ExemplarKind>());
  e.kind = kind.value_or(lessons::ExemplarKind::repair);
  if (const toml::node* n = t.get("score");  // (a NaN is no number from 0 to 1)
      n == nullptr || !n->is_number() || !(n->value<double>().value_or(-1) >= 0 && *n->value<double>() <= 1))
    add(n ? line_of(*n) : 1, "score", "must be a number from 0 to 1");
  else
    e.score = *n->value<double>();
  if (const toml::node* n = t.get("approved"); n == nullptr || !n->is_boolean())
    add(n ? line_of(*n) : 1, "approved", "must be true or false");
  else
    e.approved = n->as_boolean()->get();
  e.approved_by = text_of("approved_by", false);
  if (e.approved && e.approved_by.empty())
    add(line_of(*t.get("approved")), "approved_by", "an approved exemplar names the person who approved it");
  const toml::array* images = t.get("images") ? t.get("images")->as_array() : nullptr;
  if (images == nullptr) {
    add(t.get("images") ? line_of(*t.get("images")) : 1, "images", "must be an array of {file, caption}");
  } else {
    if (images->size() > lessons::max_exemplar_images)
      add(line_of(*t.get("images")), "images",
          fmt::format("{} images, more than {}", images->size(), lessons::max_exemplar_images));
    for (const auto& item : *images) {
      const toml::table* image = item.as_table();
      const auto* name = image ? image->get_as<std::string>("file") : nullptr;
      const auto* caption = image ? image->get_as<std::string>("caption") : nullptr;
      const std::string file_name = name ? name->get() : "";
      if (name == nullptr || caption == nullptr || file_name.empty() || file_name == "." || file_name == ".." ||
          file_name.find('/') != std::string::npos) {
        add(line_of(item), "images", "each entry is {file = \"NAME.jpg\", caption = \"...\"} (a file of the folder)");
        continue;
      }
      // A regular file of the folder (a symbolic link could point anywhere, and would be sent to a server).
      std::error_code ec;
      if (!fs::is_regular_file(fs::symlink_status(folder / file_name, ec))) {
        add(line_of(item), "images", fmt::format("{} is missing (or not a regular file)", file_name));
        continue;
      }
      auto bytes = io::read_text((folder / file_name).string(), 4u << 20);
      if (!bytes || bytes->size() < 3 || static_cast<unsigned char>((*bytes)[0]) != 0xff ||
          static_cast<unsigned char>((*bytes)[1]) != 0xd8) {
        add(line_of(item), "images",
            fmt::format("{} is not a JPEG of at most 4 MiB{}", file_name, bytes ? "" : ": " + bytes.error().message));
        continue;
      }
      e.images.push_back({file_name, caption->get(), std::vector<std::uint8_t>(bytes->begin(), bytes->end())});
    }
  }
  std::string narrative(all.substr(close + 5));
  while (!narrative.empty() && (narrative.front() == '\n' || narrative.front() == ' ')) narrative.erase(0, 1);
  while (!narrative.empty() && (narrative.back() == '\n' || narrative.back() == ' ')) narrative.pop_back();
  e.narrative = std::move(narrative);
  if (e.narrative.empty())
    add(static_cast<std::size_t>(std::count(all.begin(), all.end(), '\n')), "narrative", "missing");
  if (std::error_code ec; fs::is_regular_file(fs::symlink_status(folder / "telemetry.txt", ec))) {
    auto telemetry = io::read_text((folder / "telemetry.txt").string(), 64u << 10);
    if (!telemetry)
      add(1, "telemetry.txt", telemetry.error().message);
    else
      e.telemetry = std::move(*telemetry);
  }
  if (!problems.empty()) {
    std::string message = problems.front();
    for (std::size_t i = 1; i < problems.size(); ++i) message += "\n" + problems[i];
    return fail(errc::invalid_input, std::move(message));
  }
  return e;
}

BankReport load_bank(const fs::path& dir) {
  BankReport report;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    report.problems.push_back(dir.string() + ": not a directory of exemplars");
    return report;
  }
  // Folders holding an exemplar.md, each read once: the digest is of the bytes that are served.
  std::vector<fs::path> folders;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    std::error_code status_ec;
    if (fs::is_directory(it->symlink_status(status_ec)) &&
        fs::is_regular_file(fs::symlink_status(it->path() / "exemplar.md", status_ec)))
      folders.push_back(it->path());
  }
  if (ec) report.problems.push_back(fmt::format("{}: cannot list it: {}", dir.string(), ec.message()));
  std::sort(folders.begin(), folders.end());
  std::uint64_t digest = fnv1a("");
  std::size_t image_bytes = 0;
  for (const auto& folder : folders) {
    auto e = read_exemplar(folder);
    if (!e) {
      report.problems.push_back(e.error().message);
      continue;
    }
    for (const auto& image : e->images) image_bytes += image.bytes.size();
    if (image_bytes > max_bank_image_bytes) {  // (at most one exemplar, 48 MiB, beyond the limit is ever held)
      report.problems.push_back(
          fmt::format("{}: its images total more than {} MiB, the most a bank may hold (it is "
                      "read whole when the config loads); {} and the folders after it were not "
                      "read",
                      dir.string(), max_bank_image_bytes >> 20, folder.filename().string()));
      report.exemplars.clear();
      return report;
    }
    digest =
        fnv1a(fmt::format("{:016x}{}\n{}\n{}\n{}", digest, e->id, format_exemplar(*e), e->telemetry, e->images.size()));
    for (const auto& image : e->images)
      digest =
          fnv1a(fmt::format("{:016x}{}", digest,
                            std::string_view(reinterpret_cast<const char*>(image.bytes.data()), image.bytes.size())));
    report.exemplars.push_back(std::move(*e));
  }
  if (!folders.empty()) report.digest = fmt::format("{:016x}", digest);
  return report;
}

result<BankReport> read_bank(const fs::path& dir) {
  BankReport report = load_bank(dir);
  if (report.problems.empty()) return report;
  std::string message = fmt::format("the example bank {} is invalid:", dir.string());
  for (const auto& p : report.problems) message += "\n  " + p;
  return fail(errc::invalid_input, std::move(message));
}

namespace {

struct Candidate {
  ResultLine line;
  double score = 0;
  std::vector<TraceEvent> events;
};

// The narrative of a repaired episode from its trace: the windows that passed, the flag, the judge's diagnosis and
// plan's segments, the expectation and how it came out, the end.
std::string narrative_of(const Candidate& c, const std::string& instruction) {
  int passed = 0;
  std::string flag, diagnosis, expectation, outcome;
  std::vector<std::string> segments;
  for (const auto& e : c.events) {
    if (e.kind == EventKind::screening && flag.empty() && e.risk >= 0) ++passed;
    if (e.kind == EventKind::flag && flag.empty()) flag = e.detail;
    if (e.kind == EventKind::verdict && diagnosis.empty() && e.detail.starts_with("intervene")) diagnosis = e.detail;
    if (e.kind == EventKind::repair_segment) segments.push_back(e.detail);
    if (e.kind == EventKind::expectation && outcome.empty()) outcome = e.detail;
  }
  std::string segment_text;
  for (std::size_t i = 0; i < segments.size(); ++i)
    segment_text += fmt::format("{}segment {}: {}", i == 0 ? "" : "; ", i + 1, segments[i]);
  const int before_flag = passed > 0 ? passed - 1 : 0;  // (the flagged window's own screening is counted too)
  return fmt::format(
      "Task: {}\n\n{}: {}\n\nThe judge was called on it and answered: {}\n\nThe repair ran {} segments ({}), then "
      "handed back.\n\n{}\n\nThe policy went on and the task succeeded after {} steps.",
      instruction,
      before_flag == 0 ? std::string("The screener flagged the first window it saw")
                       : fmt::format("{} windows passed the screener; then it flagged one", before_flag),
      flag.empty() ? "(no reason recorded)" : flag, diagnosis.empty() ? "(none recorded)" : diagnosis, segments.size(),
      segment_text.empty() ? "none" : segment_text,
      outcome.empty() ? "No verification window came: the policy finished the task first."
                      : "The next window verified the expectation: " + outcome,
      c.line.steps);
}

}  // namespace

result<BuildReport> build_examples(const EvalConfig& config, const std::string& results_dir, const std::string& bank,
                                   int per_task, const std::vector<std::string>& evaluation_sets) {
  // A learning run's results only: its manifest names a learning set, and no line is an evaluation scene.
  auto manifest_text = io::read_text((fs::path(results_dir) / "manifest.json").string(), 1u << 20);
  if (!manifest_text) return unexpected{manifest_text.error()};
  auto manifest = parse_manifest(*manifest_text, (fs::path(results_dir) / "manifest.json").string());
  if (!manifest) return unexpected{manifest.error()};
  if (auto purpose = set_purpose(manifest->set); !purpose || *purpose != SetPurpose::learning)
    return fail(errc::invalid_input,
                fmt::format("{} ran the set {}, which is not a learning set: exemplars come from learning runs only",
                            results_dir, manifest->set));
  auto file = read_results((fs::path(results_dir) / "results.jsonl").string());
  if (!file) return unexpected{file.error()};
  if (file->lines.empty())
    return fail(errc::invalid_input, fmt::format("{}/results.jsonl holds no result lines", results_dir));
  // Every line's scene, against the evaluation sets (the learning mode's own check).
  std::vector<EpisodeId> episodes;
  for (const auto& l : file->lines)
    if (std::find(episodes.begin(), episodes.end(), l.id()) == episodes.end()) episodes.push_back(l.id());
  if (auto guarded = check_learning_set(config, manifest->set, episodes, evaluation_sets); !guarded)
    return unexpected{guarded.error()};
  std::map<std::string, const ResultLine*> alone;
  for (const auto& l : file->lines)
    if (l.arm == Arm::alone) alone[l.id().name()] = &l;
  std::map<std::string, std::vector<Candidate>> by_task;
  BuildReport report;
  for (const auto& l : file->lines) {
    if (!supervised(l.arm) || !l.success || l.interventions != 1 || l.trace.empty()) continue;
    const auto a = alone.find(l.id().name());
    if (a == alone.end() || a->second->success) continue;
    Candidate c{l, 0, {}};
    auto events = read_trace((fs::path(results_dir) / l.trace).string());
    if (!events) return unexpected{events.error()};
    c.events = std::move(*events);
    bool held = false;
    for (const auto& e : c.events)
      if (e.kind == EventKind::expectation && e.detail.starts_with("held")) held = true;
    c.score = (held ? 1.0 : 0.5) * 100.0 / (100.0 + static_cast<double>(l.steps)) * 2.0 / (1.0 + l.judge_calls);
    ++report.candidates;
    by_task[l.task].push_back(std::move(c));
  }
  for (auto& [task, candidates] : by_task) {
    std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
      return a.score != b.score ? a.score > b.score : a.line.id().name() < b.line.id().name();
    });
    for (int k = 0; k < per_task && k < static_cast<int>(candidates.size()); ++k) {
      const Candidate& c = candidates[static_cast<std::size_t>(k)];
      Exemplar e;
      e.episode = c.line.id().name();
      e.id = fmt::format("{}-{}-{}-{}-{}", c.line.task, c.line.seed, c.line.episode, to_string(config.policy.kind),
                         to_string(c.line.arm));
      std::transform(e.id.begin(), e.id.end(), e.id.begin(), [](unsigned char ch) { return std::tolower(ch); });
      e.task = c.line.task;
      e.instruction = builtin_instruction(c.line.task);
      e.policy = std::string(to_string(config.policy.kind));
      e.family = lessons::family_of(e.instruction);
      e.kind = lessons::ExemplarKind::repair;
      e.score = std::min(1.0, c.score);
      e.narrative = narrative_of(c, e.instruction);
      const fs::path folder = fs::path(bank) / e.id;
      std::error_code ec;
      if (auto existing = read_exemplar(folder); existing && existing->approved) {  // a person's approval stands
        report.kept.push_back(folder.string());
        continue;
      }
      fs::create_directories(folder, ec);
      if (ec) return fail(errc::adapter_failure, fmt::format("cannot make {}: {}", folder.string(), ec.message()));
      // The montages the judge was shown, in call order (the fault's window first), at most 12.
      const std::string stem = fs::path(c.line.trace).replace_extension().string();
      for (int call = 1; call <= lessons::max_exemplar_images; ++call) {
        const fs::path montage = fs::path(results_dir) / fmt::format("{}.judge-{}.jpg", stem, call);
        if (!fs::exists(montage)) break;
        const std::string name = fmt::format("{:02}-judge-{}.jpg", call, call);
        fs::copy_file(montage, folder / name, fs::copy_options::overwrite_existing, ec);
        if (ec) return fail(errc::adapter_failure, fmt::format("cannot copy {}: {}", montage.string(), ec.message()));
        e.images.push_back({name,
                            call == 1 ? "the window the judge was called on: the fault"
                                      : fmt::format("judge call {}: the window after the repair", call),
                            {}});
      }
      std::string telemetry;
      int kept = 0;
      for (const auto& ev : c.events)
        if (kept < 40 &&
            (ev.kind == EventKind::flag || ev.kind == EventKind::verdict || ev.kind == EventKind::repair_segment ||
             ev.kind == EventKind::expectation || ev.kind == EventKind::episode_end)) {
          telemetry += fmt::format("{:8.2f} s  {}  chunks {}-{}  {}\n", to_seconds(ev.start), to_string(ev.kind),
                                   ev.chunk_first, ev.chunk_last, ev.detail);
          ++kept;
        }
      if (auto w = write_file_atomically((folder / "telemetry.txt").string(), telemetry); !w)
        return unexpected{w.error()};
      if (auto w = write_file_atomically((folder / "exemplar.md").string(), format_exemplar(e)); !w)
        return unexpected{w.error()};
      report.written.push_back(folder.string());
    }
  }
  return report;
}

result<void> approve_example(const std::string& bank, const std::string& id, const std::string& by) {
  if (by.empty() || !valid_utf8(by) ||
      std::any_of(by.begin(), by.end(), [](char c) { return static_cast<unsigned char>(c) < 0x20 || c == 0x7f; }))
    return fail(errc::invalid_input,
                "an approval names the person who read the exemplar (--by NAME, printable UTF-8 text)");
  const fs::path folder = fs::path(bank) / id;
  auto e = read_exemplar(folder);
  if (!e) return unexpected{e.error()};
  e->approved = true;
  e->approved_by = by;
  return write_file_atomically((folder / "exemplar.md").string(), format_exemplar(*e));
}

}  // namespace spotter::eval
