// The learning mode with a VLM judge, the paper's reset-and-retry: the episodes the judge's supervision failed run
// again from the same reset with the judge told what happened, and the judge drafts one general lesson from the
// two attempts. The harness owns the lesson's evidence and confidence, and validates the draft like a file.
#include "vlm_learning.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <filesystem>
#include <set>

#include "episode.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/responses.hpp"
#include "spotter/backends/vlm/vlm_judge.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/trace_file.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/retrieval.hpp"
#include "spotter/rules/screening_rules.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"

namespace spotter::eval {
namespace fs = std::filesystem;
using lessons::Lesson;

namespace {

constexpr std::size_t max_events_told = 16;  // of one attempt, in the retry's briefing and the drafting prompt
constexpr std::size_t max_event_chars = 300;

/// One attempt in words: what the screener flagged, what the judge said and did, how its expectations came out,
/// and how the episode ended (the learning mode's outcome). Repeated lines are said once.
std::string attempt_in_words(const std::vector<TraceEvent>& events, const ResultLine& line) {
  std::string out, last;
  std::size_t told = 0, left_out = 0;
  for (const auto& e : events) {
    std::string_view what;
    switch (e.kind) {
      case EventKind::flag:
        what = "the screener flagged a window";
        break;
      case EventKind::verdict:
        what = "the judge answered";
        break;
      case EventKind::repair_segment:
        what = "a repair segment ran";
        break;
      case EventKind::expectation:
        what = "the expectation came out";
        break;
      case EventKind::plan_rejected:
        what = "a plan was refused";
        break;
      default:
        continue;
    }
    std::string item = fmt::format("- {}: {}\n", what, printable_excerpt(e.detail, max_event_chars));
    if (item == last) continue;
    last = item;
    if (told == max_events_told) {
      ++left_out;
      continue;
    }
    out += item;
    ++told;
  }
  if (told == 0) out += "- the screener flagged nothing the judge acted on\n";
  if (left_out > 0) out += fmt::format("- ({} more events left out)\n", left_out);
  out += fmt::format("- the end: {} after {} steps and {} repairs; the task {}\n", line.end, line.steps,
                     line.interventions, line.success ? "succeeded" : "failed");
  return out;
}

result<std::string> attempt_of(const std::string& results_dir, const ResultLine& line) {
  if (line.trace.empty()) return fail(errc::invalid_input, line.id().name() + " has no trace");
  auto events = read_trace((fs::path(results_dir) / line.trace).string());
  if (!events) return unexpected{events.error()};
  return attempt_in_words(*events, line);
}

std::string draft_schema() {
  return R"({"type":"object","properties":{"nothing_general":{"type":"boolean"},)"
         R"("kind":{"type":"string","enum":["primitive","perception","strategy","failure","infra"]},)"
         R"("title":{"type":"string"},"applies_when":{"type":"string"},)"
         R"("keywords":{"type":"array","items":{"type":"string"},"minItems":5,"maxItems":12},)"
         R"("conclusion":{"type":"string"},"why":{"type":"string"},"how_to_apply":{"type":"string"},)"
         R"("falsify":{"type":"string"}},"required":["nothing_general","kind","title","applies_when","keywords",)"
         R"("conclusion","why","how_to_apply","falsify"],"additionalProperties":false})";
}

/// The drafting call's instructions (a chat conversation's system message, the Responses API's instructions).
constexpr std::string_view draft_instructions =
    "You supervised a robot arm that runs a learned policy, on a learning episode, twice from the same reset. If "
    "the two attempts teach one GENERAL lesson, physical or perceptual knowledge that holds on other tasks and "
    "scenes (for example: grasp a long object in its middle, where it does not slip), write it; otherwise reply "
    "with nothing_general true. Never name this scene's positions, offsets or angles, a task's name or a seed: a "
    "lesson must hold elsewhere.\n"
    "Reply with JSON only: {\"nothing_general\": bool, \"kind\": \"primitive\" | \"perception\" | \"strategy\" "
    "| \"failure\" | \"infra\", \"title\": an imperative title opening with a verb, no full stop, at most 90 "
    "characters, \"applies_when\": one sentence, \"keywords\": 5 to 12 lower-case symptom phrases (words a "
    "screener or judge would use when it applies), \"conclusion\": one sentence, \"why\": what the attempts "
    "showed, \"how_to_apply\": what to do, \"falsify\": what would show the lesson wrong}.";

std::string draft_prompt(const std::string& instruction, const std::string& first, const std::string& second) {
  return fmt::format(
      "A GENERAL lesson from a learning episode (task: {}). The first attempt failed:\n{}\nThe second attempt, "
      "when you knew how the first went:\n{}",
      instruction.empty() ? "(no instruction)" : instruction, first, second);
}

/// A scene's names a lesson must not carry: the built-in tasks' ids, the episode's name, a seed.
std::string names_the_scene(const Lesson& l, const std::string& episode) {
  std::string text =
      l.title + "\n" + l.applies_when + "\n" + l.conclusion + "\n" + l.why + "\n" + l.how_to_apply + "\n" + l.falsify;
  for (const auto& k : l.keywords) text += "\n" + k;
  std::vector<std::string> names = {episode, episode.substr(0, episode.find(':')), "seed"};  // (its task)
  for (const auto& task : sim::builtin_tasks()) names.push_back(task.id);
  for (const auto& name : names)
    if (rules::contains_case_insensitive(text, name)) return name;
  return "";
}

}  // namespace

LessonDraft read_lesson_draft(std::string_view reply, const std::string& instruction,
                              const lessons::Evidence& evidence) {
  LessonDraft d;
  auto object = json::extract_object(reply);  // (a model may fence its JSON, as the judge's replies may)
  auto parsed = object ? json::parse(*object) : result<json::Value>(unexpected{object.error()});
  if (!parsed || !parsed->is_object()) {
    d.problems.push_back(parsed ? "the reply is not a JSON object"
                                : "the reply is not JSON: " + parsed.error().message);
    return d;
  }
  if (const json::Value* none = parsed->find("nothing_general"); none != nullptr && none->is_bool() && none->boolean())
    return d;
  const auto text = [&](const char* key) {
    const json::Value* v = parsed->find(key);
    if (v == nullptr || !v->is_string()) {
      d.problems.push_back(fmt::format("{}: missing or not a string", key));
      return std::string();
    }
    return v->string();
  };
  Lesson l;
  const std::string kind = text("kind");
  if (auto k = from_string<lessons::LessonKind>(kind))
    l.kind = *k;
  else if (!kind.empty())
    d.problems.push_back(fmt::format("kind: \"{}\" is not a kind", printable_excerpt(kind, 40)));
  l.title = text("title");
  l.applies_when = text("applies_when");
  l.conclusion = text("conclusion");
  l.why = text("why");
  l.how_to_apply = text("how_to_apply");
  l.falsify = text("falsify");
  if (const json::Value* k = parsed->find("keywords"); k != nullptr && k->is_array()) {
    for (const auto& item : k->array()) {
      if (!item.is_string()) {
        d.problems.push_back("keywords: an item is not a string");
        continue;
      }
      std::string keyword = item.string();  // lower case, as the format asks (an easy slip to forgive)
      std::transform(keyword.begin(), keyword.end(), keyword.begin(),
                     [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
      l.keywords.push_back(std::move(keyword));
    }
  } else {
    d.problems.push_back("keywords: missing or not an array");
  }
  if (!d.problems.empty()) return d;
  while (!l.title.empty() && (l.title.back() == '.' || l.title.back() == ' ')) l.title.pop_back();
  l.id = lessons::id_from_title(l.title);
  l.evidence = {evidence};
  l.confidence = lessons::confidence_from(l.evidence);
  l.scope = lessons::scope_for(instruction);
  if (const std::string named = names_the_scene(l, evidence.episode); !named.empty())
    d.problems.push_back(fmt::format("names the scene (\"{}\"): a lesson must be general", named));
  const std::string file = (l.id.empty() ? std::string("untitled") : l.id) + ".md";
  for (auto& p : lessons::validate_lesson(lessons::format_lesson(l), file)) d.problems.push_back(std::move(p));
  if (d.problems.empty()) d.lesson = std::move(l);
  return d;
}

namespace {

/// A draft of an id already in the inbox corroborates it (the same kind): the evidence is joined, the ladder
/// climbed, and the scope widened to any when the two drafts' families differ. Another kind under that id, or a
/// file that does not read, is a conflict: the path is empty and `conflict` says why.
result<std::string> write_draft(const fs::path& inbox, Lesson l, std::string& conflict) {
  const fs::path path = inbox / (l.id + ".md");
  if (std::error_code ec; fs::exists(path, ec)) {
    auto text = io::read_text(path.string(), 1u << 20);
    auto earlier = text ? lessons::parse_lesson(*text, path) : unexpected{text.error()};
    if (!earlier) {
      conflict = fmt::format("{} holds this id and does not read: {}", path.string(), earlier.error().message);
      return std::string();
    }
    if (earlier->kind != l.kind) {
      conflict = fmt::format("{} holds this id as a lesson of kind {}", path.string(), to_string(earlier->kind));
      return std::string();
    }
    for (const auto& e : l.evidence)
      if (std::find(earlier->evidence.begin(), earlier->evidence.end(), e) == earlier->evidence.end())
        earlier->evidence.push_back(e);
    earlier->confidence = lessons::confidence_from(earlier->evidence);
    if (earlier->scope != l.scope) earlier->scope = lessons::Scope::any;
    l = std::move(*earlier);
  }
  if (auto written = write_file_atomically(path.string(), lessons::format_lesson(l)); !written)
    return unexpected{written.error()};
  return path.string();
}

std::string file_name_of(std::string episode) {
  std::replace(episode.begin(), episode.end(), ':', '-');
  return episode;
}

const ResultLine* supervised_line(const ResultsFile& file, const EpisodeId& id) {
  const ResultLine* found = nullptr;
  for (const auto& l : file.lines)
    if (l.arm == Arm::spotter && l.id() == id) found = &l;  // (a rerun's line wins)
  return found;
}

/// The drafting call, on the judge's API: a fresh conversation whose instructions are the drafting rules.
class Drafter {
 public:
  Drafter(const VlmSettings& v, std::string key)
      : v_(v), clock_(context_), http_(context_.get_executor(), detail::vlm_http_options(v)), key_(std::move(key)) {
    if (v.api == JudgeApi::chat) {
      auto pool = vlm::ReplicaPool::parse(fmt::format("{}", fmt::join(v.urls, ",")));
      if (pool) replicas_.emplace(std::move(*pool));  // (the config's URLs were checked when it loaded)
      chat_.emplace(http_, clock_, vlm::ChatEndpoint{"", v.model, key_, v.thinking, from_seconds(v.timeout_s), 0},
                    transport::RetryOptions{}, 1, replicas_ ? &*replicas_ : nullptr);
    }
  }
  result<vlm::TurnReply> ask(const std::string& text, const std::string& session) {
    const vlm::TurnOptions turn{false, clock_.now() + from_seconds(v_.decision_deadline_s)};
    result<result<vlm::TurnReply>> reply = fail(errc::adapter_failure, "no drafting API");
    if (chat_) {
      vlm::JudgeOptions o;
      o.max_tokens = 3000;  // the judge's: a thinking model's reasoning counts in it
      o.session = session;
      vlm::ChatConversation<RealClock> conversation(*chat_, std::string(draft_instructions), o);
      reply = run_to_completion(clock_, conversation.turn({vlm::ContentPart::of_text(text)}, draft_schema(), "", turn));
    } else {
      vlm::ResponsesConversation<RealClock> conversation(
          http_, clock_,
          vlm::ResponsesEndpoint{v_.urls.front(), v_.model, key_, v_.reasoning_effort, from_seconds(v_.timeout_s), 0,
                                 true},
          std::string(draft_instructions), transport::RetryOptions{}, 1, 110'000, 3000);
      reply = run_to_completion(clock_, conversation.turn({vlm::ContentPart::of_text(text)}, draft_schema(), "", turn));
    }
    if (!reply) return unexpected{reply.error()};
    if (*reply) usage_ += (*reply)->usage;
    return std::move(*reply);
  }
  const Usage& usage() const noexcept { return usage_; }

 private:
  const VlmSettings& v_;
  asio::io_context context_;
  RealClock clock_;
  transport::HttpClient http_;
  std::string key_;
  std::optional<vlm::ReplicaPool> replicas_;
  std::optional<vlm::ChatClient<RealClock>> chat_;
  Usage usage_;
};

/// OUT/drafting.txt: one line per episode whose draft is done, "EPISODE OUTCOME [PATH]" (drafted, rejected,
/// nothing-general), so that a second run asks no model again for it and still reports it.
struct Ledger {
  std::string path, text;
  std::map<std::string, std::pair<std::string, std::string>> done;  // episode -> (outcome, path)

  static result<Ledger> read(const fs::path& path) {
    Ledger l;
    l.path = path.string();
    if (std::error_code ec; !fs::exists(path, ec)) return l;
    auto text = io::read_text(l.path, 16u << 20);
    if (!text) return unexpected{text.error()};  // never a silent restart (every episode would be asked again)
    l.text = std::move(*text);
    std::string_view rest = l.text;
    while (!rest.empty()) {
      const std::string_view line = detail::take_line(rest);
      const auto first = line.find(' ');
      if (first == std::string_view::npos) continue;
      const auto second = line.find(' ', first + 1);
      l.done[std::string(line.substr(0, first))] = {
          std::string(line.substr(first + 1, second == std::string_view::npos ? second : second - first - 1)),
          second == std::string_view::npos ? std::string() : std::string(line.substr(second + 1))};
    }
    return l;
  }
  result<void> add(const std::string& episode, const std::string& outcome, const std::string& file) {
    text += episode + " " + outcome + (file.empty() ? "" : " " + file) + "\n";
    done[episode] = {outcome, file};
    return write_file_atomically(path, text);
  }
};

}  // namespace

result<LearnReport> learn_with_vlm_judge(const EvalConfig& config, const LearnOptions& options,
                                         const std::vector<EpisodeId>& set) {
  const VlmSettings& v = config.supervisor.vlm;
  if (v.urls.empty()) return fail(errc::invalid_input, "supervisor.vlm.urls is empty");
  auto key = detail::api_key(v);
  if (!key) return unexpected{key.error()};
  LearnReport report;
  const fs::path inbox = fs::path(options.out) / "inbox";
  std::error_code ec;
  fs::create_directories(inbox / "rejected", ec);
  if (ec) return fail(errc::adapter_failure, fmt::format("cannot make {}: {}", inbox.string(), ec.message()));
  // 1. The judge supervises every episode (with the policy alone beside it, for `spotter examples build`), with
  //    the config's lessons: it learns on top of what it was given.
  EvalConfig c = config;
  c.run.arms = {Arm::alone, Arm::spotter};
  c.run.set = options.set;
  auto first = run_trial(c, set, options, "default");
  if (!first) return unexpected{first.error()};
  report.infra_failures = first->infra;
  if (!first->file || first->infra > 0) {  // what a server cut short is run again before anything is retried
    report.interrupted = !first->file;
    return report;
  }
  // 2. Each episode it failed, again from the same reset, told of the first attempt. The retries' directory is
  //    named by the episodes it holds (a rerun that fails other episodes retries them in another one).
  auto told = std::make_shared<std::map<std::string, std::string>>();
  std::vector<EpisodeId> failed;
  std::string names;
  for (const auto& id : set) {
    const ResultLine* line = supervised_line(*first->file, id);
    if (line == nullptr || line->success || line->infra_failure) continue;
    auto words = attempt_of(first->dir, *line);
    if (!words) return unexpected{words.error()};
    (*told)[id.name()] = std::move(*words);
    failed.push_back(id);
    report.retried.push_back(id.name());
    names += id.name() + "\n";
  }
  if (failed.empty()) return report;
  c.run.arms = {Arm::spotter};
  c.supervisor.earlier_attempts = told;
  auto retry = run_trial(c, failed, options, fmt::format("retry-{:08x}", fnv1a(names) & 0xffffffffu));
  if (!retry) return unexpected{retry.error()};
  report.infra_failures = retry->infra;
  if (!retry->file || retry->infra > 0) {
    report.interrupted = !retry->file;
    return report;
  }
  // 3. One drafting call per retried episode not drafted before; a failed call is reported and asked again by the
  //    next run.
  auto ledger = Ledger::read(fs::path(options.out) / "drafting.txt");
  if (!ledger) return unexpected{ledger.error()};
  Drafter drafter(v, *key);
  const auto note = [&report](const std::string& episode, const std::string& outcome, const std::string& file) {
    if (outcome == "drafted" && std::find(report.drafts.begin(), report.drafts.end(), file) == report.drafts.end())
      report.drafts.push_back(file);
    if (outcome == "nothing-general") report.nothing_general.push_back(episode);
  };
  for (const auto& id : failed) {
    if ((options.stop != nullptr && options.stop->load()) || (options.cancel != nullptr && options.cancel->load())) {
      report.interrupted = true;
      break;
    }
    const ResultLine* second = supervised_line(*retry->file, id);
    if (second == nullptr) continue;
    if (second->success) report.rescued_by_retry.push_back(id.name());
    if (const auto earlier = ledger->done.find(id.name()); earlier != ledger->done.end()) {  // an earlier run's
      note(id.name(), earlier->second.first, earlier->second.second);
      if (earlier->second.first == "rejected") report.rejected.push_back(earlier->second.second + ": (an earlier run)");
      continue;
    }
    auto second_words = attempt_of(retry->dir, *second);
    if (!second_words) return unexpected{second_words.error()};
    const std::string instruction = builtin_instruction(id.task);
    auto reply = drafter.ask(draft_prompt(instruction, (*told)[id.name()], *second_words), id.name());
    if (!reply) {
      report.draft_failures.push_back(fmt::format("{}: {}", id.name(), reply.error().message));
      continue;
    }
    const lessons::Evidence evidence{
        id.name(), fmt::format("{}: the VLM judge's supervision failed; a retry told of it {}", options.set,
                               second->success ? "succeeded" : "failed too")};
    LessonDraft d = read_lesson_draft(reply->text, instruction, evidence);
    std::string outcome = "nothing-general", file;
    if (d.lesson) {
      std::string conflict;
      auto written = write_draft(inbox, std::move(*d.lesson), conflict);
      if (!written) return unexpected{written.error()};
      if (written->empty()) {
        d.problems.push_back(conflict);
      } else {
        outcome = "drafted";
        file = *written;
      }
    }
    if (!d.problems.empty()) {
      std::string text = fmt::format("# {}: the judge's draft was refused\n", id.name());
      for (const auto& p : d.problems) text += "# " + p + "\n";
      text += reply->text + "\n";
      const fs::path path = inbox / "rejected" / (file_name_of(id.name()) + ".txt");
      if (auto written = write_file_atomically(path.string(), text); !written) return unexpected{written.error()};
      report.rejected.push_back(fmt::format("{}: {}", path.string(), d.problems.front()));
      outcome = "rejected";
      file = path.string();
    }
    note(id.name(), outcome, file);
    if (auto recorded = ledger->add(id.name(), outcome, file); !recorded) return unexpected{recorded.error()};
  }
  report.draft_tokens = drafter.usage();
  return report;
}

}  // namespace spotter::eval
