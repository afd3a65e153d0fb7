#pragma once
// The VLM judge over chat completions: one conversation per episode. It opens with a briefing (the method, the
// primitive interface generated from the primitives' schema, the budgets, the verification rule); each call adds
// the instruction, the window's montage and telemetry, the events, lessons, and the previous expectation; the
// reply is decision JSON (or review JSON after a segment). An invalid reply is sent back once with the
// validator's message, then reported as invalid (never "ok"). Context (the preset's ContextLimits): the briefing
// and the last judge_turns_kept turns in full, older turns compacted to their text; past restart_tokens prompt
// tokens the conversation restarts from the briefing and a text recap, and the recap is visible in the next prompt.
#include <asio/thread_pool.hpp>
#include <memory>
#include <string>
#include <vector>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/responses.hpp"
#include "spotter/backends/vlm/vlm_screener.hpp"
#include "spotter/codec/base64.hpp"
#include "spotter/concepts.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/lessons/exemplar.hpp"
#include "spotter/lessons/retrieval.hpp"
#include "spotter/primitives/plan_parse.hpp"
#include "spotter/primitives/plan_schema.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/episode_config.hpp"

namespace spotter::vlm {

struct JudgeOptions {
  PlanRules rules;  // the primitive interface the judge is told about, and the validator of its plans
  MontageLayout layout;
  ImageFormat format = ImageFormat::jpeg;
  int jpeg_quality = 85;
  double temperature = 0.2;
  int max_tokens = 3000;
  ContextLimits context;          // the preset's: telemetry rows, turns kept, restart threshold
  bool structured_output = true;  // send response_format json_schema
  // The frozen library of general lessons: its titles go into the briefing (those of the task's family), and the
  // lessons retrieved for each call into its prompt (at most 5 deciding, 8 reviewing a repair).
  std::shared_ptr<const lessons::Library> lessons;
  std::string instruction;  // the episode's, for the briefing's index of lesson titles
  // The 1-shot example episode (ContextLimits::one_shot_example): its narrative, telemetry and at most
  // exemplar_images images open the first window's turn, and the first after a restart.
  std::shared_ptr<const lessons::Exemplar> exemplar;
  // Learning only: what an earlier attempt at this episode, from the same reset, did and how it ended (the
  // briefing says so, so that the retry tries something else).
  std::string earlier_attempt;
  int exemplar_images = 3;  // the server's images per prompt (vLLM's default config here: 4) less the window's montage
  std::string session;      // routes the conversation to one replica (e.g. TASK:SEED:EPISODE)
  duration decision_deadline = std::chrono::seconds(300);  // one decision or review, retries and re-asks included
};

/// The JSON Schema of a decision reply, built from the step schema.
inline std::string decision_json_schema(const PlanRules& rules) {
  return fmt::format(
      R"({{"type":"object","properties":{{"verdict":{{"type":"string","enum":["ok","intervene","giveup"]}},"diagnosis":{{"type":"string"}},"expectation":{{"type":"string"}},"plan":{{"type":"array","items":{},"maxItems":{}}},"expectation_held":{{"type":"string","enum":["held","failed","cannot_tell"]}}}},"required":["verdict","diagnosis"],"additionalProperties":false}})",
      step_json_schema(rules), rules.max_steps);
}
inline std::string review_json_schema(const PlanRules& rules) {
  return fmt::format(
      R"({{"type":"object","properties":{{"decision":{{"type":"string","enum":["continue","fixed","giveup"]}},"note":{{"type":"string"}},"plan":{{"type":"array","items":{},"maxItems":{}}}}},"required":["decision"],"additionalProperties":false}})",
      step_json_schema(rules), rules.max_steps);
}

/// The briefing: the first message of every judge conversation.
inline std::string judge_briefing(const JudgeOptions& o) {
  return fmt::format(
      "You supervise a robot arm that runs a learned policy. The policy leads; you step in only when something "
      "went wrong. You see windows of executed chunks as a montage (one row per camera, columns in time order) "
      "with telemetry. For a decision reply with JSON only: {{\"verdict\": \"ok\" | \"intervene\" | \"giveup\", "
      "\"diagnosis\": short text, \"expectation\": what the next window must show if your repair worked "
      "(required with intervene), \"plan\": the first segment of the repair (required with intervene)}}. "
      "After each segment you see its execution log and a fresh image and reply {{\"decision\": \"continue\" | "
      "\"fixed\" | \"giveup\", \"note\": text, \"plan\": the next segment (with continue)}}. After a repair the "
      "next window is a verification: reply with \"expectation_held\": \"held\" | \"failed\" | \"cannot_tell\" "
      "as well; after a failed expectation try a different KIND of repair, not a new offset. Budgets: at most {} "
      "primitives per segment and per intervention.\n\n{}{}{}",
      o.rules.max_steps, primitive_interface_text(o.rules),
      o.lessons && !o.lessons->lessons.empty()
          ? "\n\nGeneral lessons learned on other episodes (titles; the relevant ones come with each call):\n" +
                lessons::title_index(*o.lessons, o.instruction)
          : std::string(),
      o.earlier_attempt.empty()
          ? std::string()
          : "\n\nA learning run: this episode was attempted before, from the same reset, and failed. What happened "
            "then:\n" +
                o.earlier_attempt + "\nWhere that went wrong, try something different this time.");
}

/// A judge conversation over chat completions: the briefing as the system message, the first turn and the last
/// context.judge_turns_kept turns in full, older turns compacted to their text, and a restart from the briefing
/// past context.restart_tokens prompt tokens (the recap then opens the next turn).
template <class Clock>
class ChatConversation {
 public:
  ChatConversation(ChatClient<Clock>& chat, std::string briefing, const JudgeOptions& options)
      : chat_(chat), briefing_(std::move(briefing)), options_(options) {
    restart();
  }

  /// One turn. A turn that fails leaves no trace in the history (its user message is rolled back).
  task<result<TurnReply>> turn(std::vector<ContentPart> parts, std::string schema, const std::string& recap,
                               TurnOptions turn_options = {}) {
    if (last_prompt_tokens_ > options_.context.restart_tokens) {
      restart();
      ++restarts_;
      parts.insert(parts.begin(), ContentPart::of_text(restart_note(recap)));
    }
    const std::size_t rollback = messages_.size();
    const std::size_t window_before = newest_window_;
    ChatMessage user;
    user.role = "user";
    user.parts = std::move(parts);
    messages_.push_back(std::move(user));
    if (turn_options.window) newest_window_ = messages_.size() - 1;
    compact();
    auto fitted = fit_images(messages_, chat_.endpoint().max_images, newest_window_);
    if (!fitted) {
      messages_.resize(rollback);
      newest_window_ = window_before;
      co_return unexpected{fitted.error()};
    }
    images_dropped_ += *fitted;
    ChatRequest request;
    request.messages = messages_;
    request.temperature = options_.temperature;
    request.max_tokens = options_.max_tokens;
    if (options_.structured_output) {
      request.schema_name = "reply";
      request.schema_json = std::move(schema);
    }
    auto reply = co_await chat_.complete(std::move(request), options_.session, turn_options.deadline);
    if (!reply) {
      messages_.resize(rollback);
      newest_window_ = window_before;
      co_return unexpected{reply.error()};
    }
    last_prompt_tokens_ = reply->usage.input_tokens;
    ChatMessage assistant;
    assistant.role = "assistant";
    assistant.parts.push_back(ContentPart::of_text(reply->content));
    messages_.push_back(std::move(assistant));
    TurnReply out;
    out.text = std::move(reply->content);
    out.usage = reply->usage;
    co_return out;
  }
  int restarts() const noexcept { return restarts_; }
  /// Images replaced by text to stay within the server's image limit, so far.
  int images_dropped() const noexcept { return images_dropped_; }
  const std::vector<ChatMessage>& messages() const noexcept { return messages_; }

 private:
  // Older turns (beyond the first after the briefing and the last judge_turns_kept) lose their images.
  void compact() {
    const std::size_t keep =
        static_cast<std::size_t>(options_.context.judge_turns_kept) * 2;  // user + assistant per turn
    for (std::size_t i = 2; i + keep < messages_.size(); ++i)
      for (auto& part : messages_[i].parts)
        if (part.is_image) part = ContentPart::of_text("[image omitted: an older turn]");
  }
  void restart() {
    messages_.clear();
    ChatMessage system;
    system.role = "system";
    system.parts.push_back(ContentPart::of_text(briefing_));
    messages_.push_back(std::move(system));
    last_prompt_tokens_ = 0;
    newest_window_ = no_window;
  }
  static constexpr std::size_t no_window = static_cast<std::size_t>(-1);

  ChatClient<Clock>& chat_;
  std::string briefing_;
  JudgeOptions options_;
  std::vector<ChatMessage> messages_;
  std::int64_t last_prompt_tokens_ = 0;
  std::size_t newest_window_ = no_window;  // the user message of the newest window
  int restarts_ = 0;
  int images_dropped_ = 0;
};

/// Models the Judge concept over a conversation backend: ChatConversation (vLLM, llama.cpp, Ollama) or
/// ResponsesConversation (GPT), which keeps the conversation server-side.
template <class Clock, class Conversation>
class VlmJudge {
 public:
  VlmJudge(Conversation& conversation, Clock& clock, asio::thread_pool& pool, const JudgeOptions& options)
      : conversation_(conversation), clock_(clock), pool_(pool), options_(options) {}

  task<result<Decision>> decide(const JudgeInput& in) {
    std::string text = fmt::format(
        "{}\nTrigger: {}\n", in.mode == JudgeMode::verification ? "VERIFICATION of the previous repair." : "DECISION.",
        in.trigger);
    if (in.expectation) text += fmt::format("Previous expectation: {}\n", *in.expectation);
    if (!in.failed_repair_kind.empty())
      text += "A repair of this kind failed; use a different kind: " + in.failed_repair_kind.text() + "\n";
    for (const auto& s : in.screenings) text += fmt::format("Screener: risk {}: {}\n", s.risk, s.reason);
    text += lessons_for(decision_situation(in), lessons::CallKind::judging);
    text +=
        fmt::format("Interventions used {} of {}.\n", in.episode.interventions_used, in.episode.interventions_budget);
    text += telemetry_text(in.window, in.episode, options_.context.telemetry_rows);
    auto image = co_await montage_url(std::span<const ChunkPtr>(in.window.chunks), options_.layout);
    if (!image) co_return unexpected{image.error()};
    text += image->caption + "\n";
    const JudgeMode mode = in.mode;
    const int restarts_before = conversation_.restarts();
    const auto parse = [this, mode](std::string_view r) { return parse_decision(r, mode, options_.rules); };
    auto reply =
        co_await ask(std::move(text), std::move(image->url), decision_json_schema(options_.rules), parse, true);
    if (!reply) co_return reply;
    if (conversation_.restarts() != restarts_before) reply->diagnosis.insert(0, restarted_mark);
    recap_ += fmt::format("- {}: {} ({})\n", mode == JudgeMode::verification ? "verification" : "decision",
                          to_string(reply->verdict), reply->diagnosis);
    co_return reply;
  }

  task<result<Review>> review(const ReviewInput& in) {
    std::string text = fmt::format("SEGMENT {} DONE: {}. Segments left {}, primitives left {}.\nExecution log:\n",
                                   in.segment_index + 1, in.report ? to_string(in.report->stop) : "?", in.segments_left,
                                   in.primitives_left);
    if (in.report != nullptr)
      for (const auto& line : in.report->log) text += "  " + line + "\n";
    if (in.act_screening)
      text +=
          fmt::format("Screener on the act chunks: risk {}: {}\n", in.act_screening->risk, in.act_screening->reason);
    text += lessons_for(review_situation(in), lessons::CallKind::repairing);
    // The fresh look: the checkpoint's cameras as a one-column montage at their full resolution, uncropped.
    auto look = std::make_shared<ChunkRecord>();
    Frame frame;
    frame.step = in.checkpoint.step;
    frame.images = in.checkpoint.images;
    MontageLayout full = options_.layout;
    full.max_columns = 1;
    full.crops.clear();
    for (const auto& named : frame.images)
      if (!named.image.empty()) {
        full.tile_width = named.image.width;
        full.tile_height = named.image.height;
      }
    look->frames.push_back(std::move(frame));
    std::vector<ChunkPtr> chunks;
    chunks.push_back(look);
    auto image = co_await montage_url(std::span<const ChunkPtr>(chunks), full);
    if (!image) co_return unexpected{image.error()};
    text += image->caption + "\n";
    const int restarts_before = conversation_.restarts();
    const auto parse = [this](std::string_view r) { return parse_review(r, options_.rules); };
    auto reply = co_await ask(std::move(text), std::move(image->url), review_json_schema(options_.rules), parse, false);
    if (reply && conversation_.restarts() != restarts_before) reply->note.insert(0, restarted_mark);
    if (reply) recap_ += fmt::format("- review of segment {}: {}\n", in.segment_index + 1, reply->note);
    co_return reply;
  }

  int restarts() const noexcept { return conversation_.restarts(); }
  /// Put in front of the diagnosis (or review note) of a call that restarted the conversation, so that the
  /// trace shows it.
  static constexpr std::string_view restarted_mark = "[conversation restarted with a recap] ";

 private:
  // One turn with the reply validated; an invalid reply goes back once with the validator's message. The
  // decision's deadline covers both.
  template <class Parse>
  task<decltype(std::declval<Parse>()(std::string_view{}))> ask(std::string text, std::string image_url,
                                                                std::string schema, Parse parse, bool window) {
    TurnOptions turn_options;
    turn_options.window = window;
    turn_options.deadline = clock_.now() + options_.decision_deadline;
    std::vector<ContentPart> parts;
    parts.push_back(ContentPart::of_text(std::move(text)));
    if (!image_url.empty()) parts.push_back(ContentPart::of_image(std::move(image_url)));
    const bool with_example = window && add_exemplar(parts);
    Usage usage;
    std::string last_error;
    for (int attempt = 0; attempt < 2; ++attempt) {
      auto reply = co_await conversation_.turn(std::move(parts), schema, recap_, turn_options);
      if (!reply) co_return unexpected{reply.error()};
      if (with_example && attempt == 0) exemplar_sent_at_restart_ = conversation_.restarts();  // (after its restart)
      usage += reply->usage;
      auto parsed = parse(reply->text);
      if (parsed) {
        parsed->usage = usage;
        co_return parsed;
      }
      last_error = parsed.error().message;
      parts.clear();
      turn_options.window = false;  // the correction shows no window
      parts.push_back(ContentPart::of_text("Your reply was invalid: " + last_error +
                                           "\nReply again with the corrected JSON object only."));
    }
    co_return fail(errc::invalid_reply, "the judge's reply was invalid twice; last: " + last_error);
  }

  // The example episode in front of a window's parts, once per conversation (again after a restart).
  bool add_exemplar(std::vector<ContentPart>& parts) const {
    if (!options_.exemplar || exemplar_sent_at_restart_ == conversation_.restarts()) return false;
    const lessons::Exemplar& e = *options_.exemplar;
    std::vector<ContentPart> example;
    example.push_back(ContentPart::of_text(fmt::format(
        "AN EXAMPLE EPISODE from the learning runs ({}, {}), for how a repair looks; the episode you supervise comes "
        "after it.\n{}\nTelemetry of the example:\n{}",
        e.episode, to_string(e.kind), e.narrative, e.telemetry)));
    for (const lessons::ExemplarImage* image : lessons::exemplar_images(e, options_.exemplar_images)) {
      example.push_back(ContentPart::of_text("Example image: " + image->caption));
      example.push_back(ContentPart::of_image("data:image/jpeg;base64," + base64(image->bytes)));
    }
    example.push_back(ContentPart::of_text("END OF THE EXAMPLE. Now the episode you supervise:"));
    parts.insert(parts.begin(), std::make_move_iterator(example.begin()), std::make_move_iterator(example.end()));
    return true;
  }

  // The call in words, for retrieving its lessons.
  static lessons::Situation decision_situation(const JudgeInput& in) {
    lessons::Situation situation;
    situation.instruction = std::string(in.episode.instruction);
    situation.evidence = std::string(in.trigger);
    for (const auto& s : in.screenings) situation.evidence += " " + s.reason;
    if (const ChunkRecord* last = in.window.empty() ? nullptr : in.window.chunks.back().get();
        last != nullptr && !last->arms.empty()) {
      situation.gripper_closed = last->arms.front().gripper_command > 0;
      situation.holding = situation.gripper_closed && last->arms.front().aperture_mm >= default_empty_grasp_mm;
    }
    situation.after_intervention = in.episode.interventions_used > 0;
    return situation;
  }
  static lessons::Situation review_situation(const ReviewInput& in) {
    lessons::Situation situation;
    situation.instruction = std::string(in.episode.instruction);
    situation.evidence = std::string(in.diagnosis);
    if (in.report != nullptr)
      for (const auto& line : in.report->log) situation.evidence += " " + line;
    situation.after_intervention = true;
    return situation;
  }
  std::string lessons_for(const lessons::Situation& situation, lessons::CallKind call) const {
    if (!options_.lessons) return "";
    const auto selected = lessons::retrieve(*options_.lessons, situation, call);
    return selected.empty() ? "" : "Lessons for this call:\n" + lessons::lessons_text(selected);
  }

  task<result<MontageImage>> montage_url(std::span<const ChunkPtr> chunks, const MontageLayout& layout) {
    return montage_data_url(pool_, clock_, chunks, layout, options_.format, options_.jpeg_quality);
  }

  Conversation& conversation_;
  Clock& clock_;
  asio::thread_pool& pool_;
  JudgeOptions options_;
  std::string recap_;                  // one line per call, for restarts
  int exemplar_sent_at_restart_ = -1;  // the conversation's restart count when the example was last sent
};

static_assert(Judge<VlmJudge<RealClock, ChatConversation<RealClock>>> &&
              Judge<VlmJudge<RealClock, ResponsesConversation<RealClock>>>);

}  // namespace spotter::vlm
