// The learning mode with a VLM judge, the paper's reset-and-retry: the episodes the judge's supervision failed run
// again from the same reset with the judge told what happened, and the judge drafts one general lesson from the
// two attempts. The harness owns the lesson's evidence and confidence, and validates the draft like a file.
#include "vlm_learning.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <filesystem>
#include <set>

#include "episode.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/vlm/chat.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/trace_file.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/retrieval.hpp"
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

std::string draft_prompt(const std::string& instruction, const std::string& first, const std::string& second) {
  return fmt::format(
      "You supervised a robot arm on a learning episode (task: {}) twice, from the same reset. The first attempt "
      "failed:\n{}\nThe second attempt, when you knew how the first went:\n{}\n"
      "If the two attempts teach one GENERAL lesson, physical or perceptual knowledge that holds on other tasks and "
      "scenes (for example: grasp a long object in its middle, where it does not slip), write it; otherwise reply "
      "with nothing_general true. Never name this scene's positions, offsets or angles, a task's name or a seed: a "
      "lesson must hold elsewhere.\n"
      "Reply with JSON only: {{\"nothing_general\": bool, \"kind\": \"primitive\" | \"perception\" | \"strategy\" "
      "| \"failure\" | \"infra\", \"title\": an imperative title opening with a verb, no full stop, at most 90 "
      "characters, \"applies_when\": one sentence, \"keywords\": 5 to 12 lower-case symptom phrases (words a "
      "screener or judge would use when it applies), \"conclusion\": one sentence, \"why\": what the attempts "
      "showed, \"how_to_apply\": what to do, \"falsify\": what would show the lesson wrong}}.",
      instruction.empty() ? "(no instruction)" : instruction, first, second);
}

/// A scene's names a lesson must not carry: the built-in tasks' ids, the episode's name, a seed.
std::string names_the_scene(const Lesson& l, const std::string& episode) {
  std::string text =
      l.title + "\n" + l.applies_when + "\n" + l.conclusion + "\n" + l.why + "\n" + l.how_to_apply + "\n" + l.falsify;
  for (const auto& k : l.keywords) text += "\n" + k;
  std::transform(text.begin(), text.end(), text.begin(), [](unsigned char c) { return std::tolower(c); });
  std::vector<std::string> names = {episode, "seed"};
  for (const auto& task : sim::builtin_tasks()) names.push_back(task.id);
  for (const auto& name : names) {
    std::string lower = name;
    std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
    if (text.find(lower) != std::string::npos) return name;
  }
  return "";
}

}  // namespace

LessonDraft read_lesson_draft(std::string_view reply, const std::string& instruction,
                              const lessons::Evidence& evidence) {
  LessonDraft d;
  auto parsed = json::parse(reply);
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
    for (const auto& item : k->array())
      if (item.is_string())
        l.keywords.push_back(item.string());
      else
        d.problems.push_back("keywords: an item is not a string");
  } else {
    d.problems.push_back("keywords: missing or not an array");
  }
  if (!d.problems.empty()) return d;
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

/// A draft of an id already in the inbox corroborates it: the evidence is joined and the ladder climbed.
result<std::string> write_draft(const fs::path& inbox, Lesson l) {
  const fs::path path = inbox / (l.id + ".md");
  if (std::error_code ec; fs::exists(path, ec)) {
    auto text = io::read_text(path.string(), 1u << 20);
    auto earlier = text ? lessons::parse_lesson(*text, path) : unexpected{text.error()};
    if (earlier && earlier->kind == l.kind) {
      for (const auto& e : l.evidence)
        if (std::find(earlier->evidence.begin(), earlier->evidence.end(), e) == earlier->evidence.end())
          earlier->evidence.push_back(e);
      earlier->confidence = lessons::confidence_from(earlier->evidence);
      l = std::move(*earlier);
    }
  }
  if (auto written = write_file_atomically(path.string(), lessons::format_lesson(l)); !written)
    return unexpected{written.error()};
  return path.string();
}

std::string file_name_of(std::string episode) {
  std::replace(episode.begin(), episode.end(), ':', '-');
  return episode;
}

/// Runs one trial of the learning set into OUT/trials/NAME and reads its supervised lines.
result<std::optional<ResultsFile>> trial(const EvalConfig& c, const std::vector<EpisodeId>& set,
                                         const LearnOptions& options, const std::string& name,
                                         std::string* results_dir) {
  RunOptions run;
  run.set_name = options.set;
  run.stop = options.stop;
  run.progress = options.progress;
  EvalConfig trial_config = c;
  trial_config.run.out = *results_dir = (fs::path(options.out) / "trials" / name).string();
  auto ran = run_evaluation(trial_config, set, run);
  if (!ran) return unexpected{ran.error()};
  if (ran->failure) return unexpected{*ran->failure};
  if (ran->interrupted) return std::optional<ResultsFile>();
  auto lines = read_results(ran->results_path);
  if (!lines) return unexpected{lines.error()};
  return std::optional<ResultsFile>(std::move(*lines));
}

const ResultLine* supervised_line(const ResultsFile& file, const EpisodeId& id) {
  const ResultLine* found = nullptr;
  for (const auto& l : file.lines)
    if (l.arm == Arm::spotter && l.id() == id) found = &l;  // (a rerun's line wins)
  return found;
}

}  // namespace

result<LearnReport> learn_with_vlm_judge(const EvalConfig& config, const LearnOptions& options,
                                         const std::vector<EpisodeId>& set) {
  if (config.supervisor.vlm.urls.empty()) return fail(errc::invalid_input, "supervisor.vlm.urls is empty");
  LearnReport report;
  // 1. The judge supervises every episode (with the policy alone beside it, for `spotter examples build`).
  EvalConfig c = config;
  c.run.arms = {Arm::alone, Arm::spotter};
  c.run.set = options.set;
  std::string first_dir, retry_dir;
  auto first = trial(c, set, options, "default", &first_dir);
  if (!first) return unexpected{first.error()};
  if (!*first) {
    report.interrupted = true;
    return report;
  }
  // 2. Each episode it failed (not cut short by a server), again from the same reset, told of the first attempt.
  auto told = std::make_shared<std::map<std::string, std::string>>();
  std::vector<EpisodeId> failed;
  for (const auto& id : set) {
    const ResultLine* line = supervised_line(**first, id);
    if (line == nullptr || line->success || line->infra_failure) continue;
    auto words = attempt_of(first_dir, *line);
    if (!words) return unexpected{words.error()};
    (*told)[id.name()] = std::move(*words);
    failed.push_back(id);
    report.retried.push_back(id.name());
  }
  if (failed.empty()) return report;
  c.run.arms = {Arm::spotter};
  c.supervisor.earlier_attempts = told;
  auto retry = trial(c, failed, options, "retry", &retry_dir);
  if (!retry) return unexpected{retry.error()};
  if (!*retry) {
    report.interrupted = true;
    return report;
  }
  // 3. One drafting call per retried episode, over chat completions to the judge's model (first URL).
  const VlmSettings& v = config.supervisor.vlm;
  auto key = detail::api_key(v);
  if (!key) return unexpected{key.error()};
  const fs::path inbox = fs::path(options.out) / "inbox";
  std::error_code ec;
  fs::create_directories(inbox / "rejected", ec);
  if (ec) return fail(errc::adapter_failure, fmt::format("cannot make {}: {}", inbox.string(), ec.message()));
  asio::io_context context;
  RealClock clock(context);
  transport::HttpOptions http_options;
  http_options.stall_after = from_seconds(v.stall_s);
  transport::HttpClient http(context.get_executor(), http_options);
  vlm::ChatClient<RealClock> chat(
      http, clock,
      vlm::ChatEndpoint{v.urls.front(), v.model, *key, v.thinking, from_seconds(v.timeout_s), v.max_images});
  for (const auto& id : failed) {
    if (options.stop != nullptr && options.stop->load()) {
      report.interrupted = true;
      break;
    }
    const ResultLine* second = supervised_line(**retry, id);
    if (second == nullptr || second->infra_failure) continue;
    if (second->success) report.rescued_by_retry.push_back(id.name());
    auto second_words = attempt_of(retry_dir, *second);
    if (!second_words) return unexpected{second_words.error()};
    const std::string instruction = builtin_instruction(id.task);
    vlm::ChatRequest request;
    request.messages.push_back(
        {"user", {vlm::ContentPart::of_text(draft_prompt(instruction, (*told)[id.name()], *second_words))}});
    request.temperature = 0.2;
    request.max_tokens = 1200;
    request.schema_name = "lesson";
    request.schema_json = draft_schema();
    auto reply =
        run_to_completion(clock, chat.complete(request, {}, clock.now() + from_seconds(v.decision_deadline_s)));
    if (!reply) return unexpected{reply.error()};
    if (!*reply)
      return fail(reply->error().code,
                  fmt::format("the judge's lesson draft for {}: {}", id.name(), reply->error().message));
    const lessons::Evidence evidence{
        id.name(), fmt::format("{}: the VLM judge's supervision failed; a retry told of it {}", options.set,
                               second->success ? "succeeded" : "failed too")};
    LessonDraft d = read_lesson_draft((*reply)->content, instruction, evidence);
    if (d.lesson) {
      auto written = write_draft(inbox, std::move(*d.lesson));
      if (!written) return unexpected{written.error()};
      if (std::find(report.drafts.begin(), report.drafts.end(), *written) == report.drafts.end())
        report.drafts.push_back(*written);
    } else if (!d.problems.empty()) {
      std::string text = fmt::format("# {}: the judge's draft was refused\n", id.name());
      for (const auto& p : d.problems) text += "# " + p + "\n";
      text += (*reply)->content + "\n";
      const fs::path path = inbox / "rejected" / (file_name_of(id.name()) + ".txt");
      if (auto written = write_file_atomically(path.string(), text); !written) return unexpected{written.error()};
      report.rejected.push_back(fmt::format("{}: {}", path.string(), d.problems.front()));
    }
  }
  report.draft_tokens = chat.counters().usage;
  return report;
}

}  // namespace spotter::eval
