#pragma once
// The VLM judge over chat completions: one conversation per episode. It opens with a briefing (the method, the
// primitive interface generated from the primitives' schema, the budgets, the verification rule); each call adds
// the instruction, the window's montage and telemetry, the events, lessons, and the previous expectation; the
// reply is decision JSON (or review JSON after a segment). An invalid reply is sent back once with the
// validator's message, then reported as invalid (never "ok"). Context: the briefing and the last `keep_turns`
// turns in full, older turns compacted to their text; past `restart_tokens` prompt tokens the conversation
// restarts from the briefing and a text recap, and the recap is visible in the next prompt.
#include <asio/thread_pool.hpp>
#include <string>
#include <vector>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/vlm_screener.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/primitives/plan_parse.hpp"
#include "spotter/primitives/plan_schema.hpp"

namespace spotter::vlm {

struct JudgeOptions {
  PlanRules rules;  // the primitive interface the judge is told about, and the validator of its plans
  MontageLayout layout;
  ImageFormat format = ImageFormat::jpeg;
  int jpeg_quality = 85;
  double temperature = 0.2;
  int max_tokens = 3000;
  int keep_turns = 20;                     // turns kept in full after the briefing (3 in the short preset)
  std::int64_t restart_tokens = 110'000;   // restart with a recap past this many prompt tokens (22k short)
  bool structured_output = true;           // send response_format json_schema
  std::string lessons;                     // general lessons retrieved for this task (the lessons issue fills it)
  std::string session;                     // routes the conversation to one replica (e.g. TASK:SEED:EPISODE)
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

inline std::string_view verdict_name(Verdict v) {
  return v == Verdict::ok ? "ok" : v == Verdict::intervene ? "intervene" : "giveup";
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
      "primitives per segment and per intervention.\n\n{}",
      o.rules.max_steps, primitive_interface_text(o.rules));
}

template <class Clock>
class VlmJudge {
 public:
  VlmJudge(ChatClient<Clock>& chat, Clock& clock, asio::thread_pool& pool, JudgeOptions options)
      : chat_(chat), clock_(clock), pool_(pool), options_(std::move(options)) {
    restart("");
  }

  task<result<Decision>> decide(const JudgeInput& in) {
    std::string text = begin_turn();
    text += fmt::format("{}\nTrigger: {}\n",
                        in.mode == JudgeMode::verification ? "VERIFICATION of the previous repair." : "DECISION.",
                        in.trigger);
    if (in.expectation) text += fmt::format("Previous expectation: {}\n", *in.expectation);
    if (!in.failed_repair_kind.empty()) {
      text += "A repair of this kind failed; use a different kind:";
      for (const auto& k : in.failed_repair_kind) text += " " + k;
      text += "\n";
    }
    for (const auto& s : in.screenings) text += fmt::format("Screener: risk {}: {}\n", s.risk, s.reason);
    if (!options_.lessons.empty()) text += "Lessons:\n" + options_.lessons + "\n";
    text += fmt::format("Interventions used {} of {}.\n", in.episode.interventions_used, in.episode.interventions_budget);
    text += telemetry_text(in.window, in.episode);
    auto image = co_await montage_url(std::span<const ChunkPtr>(in.window.chunks));
    if (!image) co_return unexpected{image.error_value()};
    const JudgeMode mode = in.mode;
    auto reply = co_await ask(std::move(text), std::move(*image), decision_json_schema(options_.rules),
                              [this, mode](std::string_view r) { return parse_decision(r, mode, options_.rules); });
    if (!reply) co_return reply;
    recap_ += fmt::format("- {}: {} ({})\n", mode == JudgeMode::verification ? "verification" : "decision",
                          verdict_name(reply->verdict), reply->diagnosis);
    co_return reply;
  }

  task<result<Review>> review(const ReviewInput& in) {
    std::string text = begin_turn();
    text += fmt::format("SEGMENT {} DONE: {}. Segments left {}, primitives left {}.\nExecution log:\n",
                        in.segment_index + 1, in.report ? to_string(in.report->stop) : "?", in.segments_left,
                        in.primitives_left);
    if (in.report != nullptr)
      for (const auto& line : in.report->log) text += "  " + line + "\n";
    if (in.act_screening)
      text += fmt::format("Screener on the act chunks: risk {}: {}\n", in.act_screening->risk, in.act_screening->reason);
    // The fresh look: the checkpoint's cameras as a one-column montage.
    auto look = std::make_shared<ChunkRecord>();
    Frame frame;
    frame.step = in.checkpoint.step;
    frame.images = in.checkpoint.images;
    look->frames.push_back(std::move(frame));
    std::vector<ChunkPtr> chunks;
    chunks.push_back(look);
    auto image = co_await montage_url(std::span<const ChunkPtr>(chunks));
    if (!image) co_return unexpected{image.error_value()};
    auto reply = co_await ask(std::move(text), std::move(*image), review_json_schema(options_.rules),
                              [this](std::string_view r) { return parse_review(r, options_.rules); });
    if (reply) recap_ += fmt::format("- review of segment {}: {}\n", in.segment_index + 1, reply->note);
    co_return reply;
  }

  /// The conversation as it will be sent next (for tests and the trace).
  const std::vector<ChatMessage>& conversation() const noexcept { return messages_; }
  int restarts() const noexcept { return restarts_; }

 private:
  // One turn: the user's text and image, the reply validated; an invalid reply goes back once with the
  // validator's message.
  template <class Parse>
  task<decltype(std::declval<Parse>()(std::string_view{}))> ask(std::string text, std::string image_url,
                                                                std::string schema, Parse parse) {
    ChatMessage user;
    user.role = "user";
    user.parts.push_back(ContentPart::of_text(std::move(text)));
    if (!image_url.empty()) user.parts.push_back(ContentPart::of_image(std::move(image_url)));
    messages_.push_back(std::move(user));
    compact();
    std::string last_error;
    Usage usage;
    for (int attempt = 0; attempt < 2; ++attempt) {
      ChatRequest request;
      request.messages = messages_;
      request.temperature = options_.temperature;
      request.max_tokens = options_.max_tokens;
      if (options_.structured_output) {
        request.schema_name = "reply";
        request.schema_json = schema;
      }
      auto reply = co_await chat_.complete(request, options_.session);
      if (!reply) co_return unexpected{reply.error_value()};
      usage += reply->usage;
      last_prompt_tokens_ = reply->usage.input_tokens;
      ChatMessage assistant;
      assistant.role = "assistant";
      assistant.parts.push_back(ContentPart::of_text(reply->content));
      messages_.push_back(std::move(assistant));
      auto parsed = parse(reply->content);
      if (parsed) {
        parsed->usage = usage;
        co_return parsed;
      }
      last_error = parsed.error_value().message;
      ChatMessage again;
      again.role = "user";
      again.parts.push_back(ContentPart::of_text(
          "Your reply was invalid: " + last_error + "\nReply again with the corrected JSON object only."));
      messages_.push_back(std::move(again));
    }
    co_return fail(errc::invalid_reply, "the judge's reply was invalid twice; last: " + last_error);
  }

  task<result<std::string>> montage_url(std::span<const ChunkPtr> chunks) {
    co_return co_await offload(pool_, clock_, [&]() -> result<std::string> {
      const Montage montage = build_montage(chunks, options_.layout);
      if (montage.image.empty()) return std::string();
      return data_url(montage.image, options_.format, options_.jpeg_quality);
    });
  }

  // Older turns (beyond the first after the briefing and the last keep_turns) lose their images.
  void compact() {
    const std::size_t keep = static_cast<std::size_t>(options_.keep_turns) * 2;  // user + assistant per turn
    if (messages_.size() <= 2 + keep) return;
    for (std::size_t i = 2; i + keep < messages_.size(); ++i) {
      auto& parts = messages_[i].parts;
      for (auto& part : parts)
        if (part.is_image) part = ContentPart::of_text("[image omitted: an older turn]");
    }
  }

  void restart(const std::string& recap) {
    messages_.clear();
    ChatMessage system;
    system.role = "system";
    system.parts.push_back(ContentPart::of_text(judge_briefing(options_)));
    messages_.push_back(std::move(system));
    if (!recap.empty()) {
      ++restarts_;
      pending_recap_ = true;
    }
  }
  // Past the token threshold the conversation restarts; the next prompt says so and carries the recap:
  // visibly, never silently.
  std::string begin_turn() {
    if (last_prompt_tokens_ > options_.restart_tokens) {
      restart(recap_);
      last_prompt_tokens_ = 0;
    }
    if (!pending_recap_) return {};
    pending_recap_ = false;
    return "The conversation was restarted to stay within the context budget. What happened so far:\n" + recap_ +
           "\n";
  }

  ChatClient<Clock>& chat_;
  Clock& clock_;
  asio::thread_pool& pool_;
  JudgeOptions options_;
  std::vector<ChatMessage> messages_;
  std::string recap_;
  bool pending_recap_ = false;
  int restarts_ = 0;
  std::int64_t last_prompt_tokens_ = 0;
};

}  // namespace spotter::vlm
