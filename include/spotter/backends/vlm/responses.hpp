#pragma once
// The Responses API client (GPT): input_text / input_image parts, the conversation continued server-side with
// previous_response_id, reasoning effort, text.format json_schema, usage with cached and reasoning tokens. The
// instructions (the briefing) are sent with every call, since previous_response_id does not carry them. When the
// server no longer has the conversation, it is restarted with the briefing and a recap — visibly: the restart is
// counted and the recap is part of the next input.
#include <fmt/format.h>

#include <random>
#include <string>
#include <vector>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/retry.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"

namespace spotter::vlm {

struct ResponsesEndpoint {
  std::string base_url;  // e.g. https://api.openai.com (without /v1)
  std::string model;
  std::string api_key;                      // never logged
  std::string reasoning_effort = "medium";  // empty: not sent
  duration timeout = std::chrono::seconds(300);
};

struct ResponsesRequest {
  std::string instructions;
  std::vector<ContentPart> input;  // one user message
  std::string previous_response_id;
  int max_output_tokens = 3000;
  std::string schema_name;
  std::string schema_json;
};

struct ResponsesReply {
  std::string id;
  std::string text;  // the output_text parts of the message items, joined
  Usage usage;
};

/// The exact JSON body of a request.
inline std::string responses_request_body(const ResponsesEndpoint& endpoint, const ResponsesRequest& request) {
  std::string out = "{\"model\":";
  append_json_string(out, endpoint.model);
  out += ",\"instructions\":";
  append_json_string(out, request.instructions);
  out += ",\"input\":[{\"role\":\"user\",\"content\":[";
  for (std::size_t i = 0; i < request.input.size(); ++i) {
    const ContentPart& part = request.input[i];
    if (i) out += ',';
    if (part.is_image) {
      out += "{\"type\":\"input_image\",\"image_url\":";
      append_json_string(out, part.image_url);
      out += ",\"detail\":\"auto\"}";
    } else {
      out += "{\"type\":\"input_text\",\"text\":";
      append_json_string(out, part.text);
      out += '}';
    }
  }
  out += "]}]";
  if (!request.previous_response_id.empty()) {
    out += ",\"previous_response_id\":";
    append_json_string(out, request.previous_response_id);
  }
  if (!endpoint.reasoning_effort.empty()) {
    out += ",\"reasoning\":{\"effort\":";
    append_json_string(out, endpoint.reasoning_effort);
    out += '}';
  }
  if (!request.schema_json.empty()) {
    out += ",\"text\":{\"format\":{\"type\":\"json_schema\",\"name\":";
    append_json_string(out, request.schema_name.empty() ? "reply" : request.schema_name);
    // Not strict: strict mode needs every property required, and a decision has optional ones.
    out += ",\"schema\":" + request.schema_json + ",\"strict\":false}}";
  }
  out += fmt::format(",\"max_output_tokens\":{},\"store\":true}}", request.max_output_tokens);
  return out;
}

/// Whether an error response says the server no longer has the previous response.
inline bool conversation_lost(long status, std::string_view body) {
  if (status != 400 && status != 404) return false;
  return body.find("previous_response_not_found") != std::string_view::npos ||
         (body.find("previous response") != std::string_view::npos && body.find("not found") != std::string_view::npos);
}

/// Reads a Responses API response; a status other than "completed" is an error naming it and its reason.
inline result<ResponsesReply> parse_responses_response(long status, std::string_view body) {
  auto parsed = detail::ok_json_body(status, body);
  if (!parsed) return unexpected{parsed.error_value()};
  ResponsesReply reply;
  if (const auto* id = detail::string_at(&*parsed, "id")) reply.id = id->string();
  const auto* state = detail::string_at(&*parsed, "status");
  if (state != nullptr && state->string() != "completed") {
    std::string reason;
    if (const auto* details = parsed->find("incomplete_details"))
      if (const auto* r = detail::string_at(details, "reason")) reason = r->string();
    if (const auto* error = parsed->find("error"))
      if (const auto* m = detail::string_at(error, "message")) reason = m->string();
    return fail(state->string() == "failed" ? errc::unavailable : errc::invalid_reply,
                fmt::format("the response is {}{}{}", state->string(), reason.empty() ? "" : ": ", reason));
  }
  const json::Value* output = parsed->find("output");
  if (output != nullptr && output->is_array())
    for (const auto& item : output->array()) {
      const auto* type = detail::string_at(&item, "type");
      const json::Value* content = item.find("content");
      if (type == nullptr || type->string() != "message" || content == nullptr || !content->is_array()) continue;
      for (const auto& part : content->array()) {
        const auto* part_type = detail::string_at(&part, "type");
        const auto* text = detail::string_at(&part, "text");
        if (part_type != nullptr && part_type->string() == "output_text" && text != nullptr)
          reply.text += text->string();
      }
    }
  if (reply.id.empty()) return fail(errc::invalid_reply, "the response has no id");
  if (reply.text.empty()) return fail(errc::invalid_reply, "the response has no output_text");
  const json::Value* usage = parsed->find("usage");
  reply.usage.input_tokens = detail::count_at(usage, "input_tokens");
  reply.usage.output_tokens = detail::count_at(usage, "output_tokens");
  reply.usage.cached_tokens =
      detail::count_at(usage == nullptr ? nullptr : usage->find("input_tokens_details"), "cached_tokens");
  reply.usage.reasoning_tokens =
      detail::count_at(usage == nullptr ? nullptr : usage->find("output_tokens_details"), "reasoning_tokens");
  return reply;
}

/// One server-side conversation (an episode's judge), continued with previous_response_id.
template <class Clock>
class ResponsesConversation {
 public:
  ResponsesConversation(HttpClient& http, Clock& clock, ResponsesEndpoint endpoint, std::string instructions,
                        RetryOptions retry = {}, std::uint64_t seed = 1, std::int64_t restart_tokens = 110'000,
                        int max_output_tokens = 3000)
      : http_(http),
        clock_(clock),
        endpoint_(std::move(endpoint)),
        instructions_(std::move(instructions)),
        retry_(retry),
        rng_(seed),
        restart_tokens_(restart_tokens),
        max_output_tokens_(max_output_tokens) {}

  /// One judge turn (the VlmJudge's conversation interface): past `restart_tokens` input tokens the
  /// conversation starts over with the recap in front of the turn.
  task<result<TurnReply>> turn(std::vector<ContentPart> parts, std::string schema, const std::string& recap) {
    if (last_input_tokens_ > restart_tokens_ && !last_id_.empty()) {
      last_id_.clear();
      ++restarts_;
      parts.insert(parts.begin(), ContentPart::of_text(restart_note(recap)));
    }
    auto reply = co_await send(std::move(parts), recap, "reply", std::move(schema), max_output_tokens_);
    if (!reply) co_return unexpected{reply.error_value()};
    last_input_tokens_ = reply->usage.input_tokens;
    TurnReply out;
    out.text = std::move(reply->text);
    out.usage = reply->usage;
    co_return out;
  }

  /// Sends one user turn. `recap` is what the turn should carry if the conversation has to restart.
  task<result<ResponsesReply>> send(std::vector<ContentPart> input, const std::string& recap, std::string schema_name,
                                    std::string schema_json, int max_output_tokens = 3000) {
    ResponsesRequest request;
    request.instructions = instructions_;
    request.input = input;
    request.previous_response_id = last_id_;
    request.max_output_tokens = max_output_tokens;
    request.schema_name = std::move(schema_name);
    request.schema_json = std::move(schema_json);
    auto response = co_await post(request);
    if (!response) co_return unexpected{response.error_value()};
    if (!last_id_.empty() && conversation_lost(response->status, response->body)) {
      // The server lost the conversation: start a new one with the recap in front of this turn.
      ++restarts_;
      request.previous_response_id.clear();
      request.input.insert(request.input.begin(),
                           ContentPart::of_text("The earlier conversation was lost on the server and restarted. What "
                                                "happened so far:\n" +
                                                recap));
      response = co_await post(request);
      if (!response) co_return unexpected{response.error_value()};
    }
    auto reply = parse_responses_response(response->status, response->body);
    if (reply) last_id_ = reply->id;
    co_return reply;
  }
  int restarts() const noexcept { return restarts_; }
  const std::string& last_response_id() const noexcept { return last_id_; }

 private:
  task<result<HttpResponse>> post(const ResponsesRequest& request) {
    const HttpRequest http = detail::json_post(endpoint_.base_url + "/v1/responses", endpoint_.api_key,
                                               responses_request_body(endpoint_, request), endpoint_.timeout);
    co_return co_await send_with_retries(http_, http, clock_, retry_, rng_);
  }

  HttpClient& http_;
  Clock& clock_;
  ResponsesEndpoint endpoint_;
  std::string instructions_;
  RetryOptions retry_;
  std::mt19937_64 rng_;
  std::int64_t restart_tokens_;
  int max_output_tokens_;
  std::int64_t last_input_tokens_ = 0;
  std::string last_id_;
  int restarts_ = 0;
};

}  // namespace spotter::vlm
