#pragma once
// The Responses API client (GPT): input_text / input_image parts, the conversation continued server-side with
// previous_response_id, reasoning effort, text.format json_schema, usage with cached and reasoning tokens. The
// instructions (the briefing) are sent with every call, since previous_response_id does not carry them. When the
// server no longer has the conversation, it is restarted with the briefing and a recap — visibly: the restart is
// counted and the recap is part of the next input.
#include <fmt/format.h>

#include <algorithm>
#include <random>
#include <string>
#include <vector>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/transport/retry.hpp"

namespace spotter::vlm {

struct ResponsesEndpoint {
  std::string base_url;  // e.g. https://api.openai.com (without /v1)
  std::string model;
  std::string api_key;                      // never logged
  std::string reasoning_effort = "medium";  // empty: not sent
  duration timeout = std::chrono::seconds(300);
  int max_images = 4;      // images per prompt the server takes; a stored conversation counts all of its turns'
  bool stateless = false;  // send the whole conversation every call (store false), for servers that do not store
};

struct ResponsesRequest {
  std::string instructions;
  std::vector<ChatMessage> history;  // earlier user and assistant messages (the stateless mode), in order
  std::vector<ContentPart> input;    // this turn's user message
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
  out += ",\"input\":[";
  const auto message = [&out](std::string_view role, const std::vector<ContentPart>& parts) {
    out += "{\"role\":";
    append_json_string(out, role);
    out += ",\"content\":[";
    const bool assistant = role == "assistant";  // its earlier replies go back as output_text
    for (std::size_t i = 0; i < parts.size(); ++i) {
      const ContentPart& part = parts[i];
      if (i) out += ',';
      if (part.is_image) {
        out += "{\"type\":\"input_image\",\"image_url\":";
        append_json_string(out, part.image_url);
        out += ",\"detail\":\"auto\"}";
      } else {
        out += assistant ? "{\"type\":\"output_text\",\"text\":" : "{\"type\":\"input_text\",\"text\":";
        append_json_string(out, part.text);
        out += '}';
      }
    }
    out += "]}";
  };
  for (const auto& m : request.history) {
    message(m.role, m.parts);
    out += ',';
  }
  message("user", request.input);
  out += ']';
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
  out += fmt::format(",\"max_output_tokens\":{},\"store\":{}}}", request.max_output_tokens, !endpoint.stateless);
  return out;
}

/// Whether an error response says the server no longer has the previous response: OpenAI answers 400 (or 404)
/// with code previous_response_not_found; vLLM answers 404 "Response with id '...' not found".
inline bool conversation_lost(long status, std::string_view body) {
  if (status != 400 && status != 404) return false;
  if (body.find("previous_response_not_found") != std::string_view::npos) return true;
  const std::string message = detail::server_message(body);
  return status == 404 && message.find("not found") != std::string::npos;
}

/// Reads a Responses API response; a status other than "completed" is an error naming it and its reason.
inline result<ResponsesReply> parse_responses_response(long status, std::string_view body) {
  auto parsed = detail::ok_json_body(status, body);
  if (!parsed) return unexpected{parsed.error()};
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

/// One judge conversation (an episode's) over the Responses API: continued server-side with
/// previous_response_id, or — stateless — sent whole every call. A stored conversation is restarted with a recap
/// before it would hold more images than the server takes per prompt (the server counts every turn's).
template <class Clock>
class ResponsesConversation {
 public:
  ResponsesConversation(transport::HttpClient& http, Clock& clock, ResponsesEndpoint endpoint, std::string instructions,
                        transport::RetryOptions retry = {}, std::uint64_t seed = 1,
                        std::int64_t restart_tokens = 110'000, int max_output_tokens = 3000)
      : http_(http),
        clock_(clock),
        endpoint_(std::move(endpoint)),
        instructions_(std::move(instructions)),
        retry_(retry),
        rng_(seed),
        restart_tokens_(restart_tokens),
        max_output_tokens_(max_output_tokens) {}

  /// One judge turn (the VlmJudge's conversation interface): past `restart_tokens` input tokens, or past the
  /// image limit, the conversation starts over with the recap in front of the turn. A failed turn is not kept.
  task<result<TurnReply>> turn(std::vector<ContentPart> parts, std::string schema, const std::string& recap,
                               TurnOptions options = {}) {
    const int images = static_cast<int>(std::count_if(parts.begin(), parts.end(), [](auto& p) { return p.is_image; }));
    const bool over_images = !endpoint_.stateless && images_in_chain_ + images > endpoint_.max_images;
    if ((last_input_tokens_ > restart_tokens_ || over_images) && (!last_id_.empty() || !history_.empty())) {
      last_id_.clear();
      history_.clear();
      images_in_chain_ = 0;
      newest_window_ = no_window;
      ++restarts_;
      parts.insert(parts.begin(), ContentPart::of_text(restart_note(recap)));
    }
    auto reply = co_await send(std::move(parts), recap, "reply", std::move(schema), max_output_tokens_, options);
    if (!reply) co_return unexpected{reply.error()};
    last_input_tokens_ = reply->usage.input_tokens;
    TurnReply out;
    out.text = std::move(reply->text);
    out.usage = reply->usage;
    co_return out;
  }

  /// Sends one user turn. `recap` is what the turn should carry if the conversation has to restart.
  task<result<ResponsesReply>> send(std::vector<ContentPart> input, const std::string& recap, std::string schema_name,
                                    std::string schema_json, int max_output_tokens = 3000, TurnOptions options = {}) {
    ResponsesRequest request;
    request.instructions = instructions_;
    request.input = std::move(input);
    request.previous_response_id = endpoint_.stateless ? std::string() : last_id_;
    request.max_output_tokens = max_output_tokens;
    request.schema_name = std::move(schema_name);
    request.schema_json = std::move(schema_json);
    if (endpoint_.stateless) {
      // The history plus this turn within the image limit: this turn's message is the last one.
      std::vector<ChatMessage> all = history_;
      ChatMessage user;  // (member by member: g++ 12 and braced lists in coroutines)
      user.role = "user";
      user.parts = request.input;
      all.push_back(std::move(user));
      const std::size_t window = options.window ? all.size() - 1 : newest_window_;
      auto fitted = fit_images(all, endpoint_.max_images, window);
      if (!fitted) co_return unexpected{fitted.error()};
      images_dropped_ += *fitted;
      request.input = std::move(all.back().parts);
      all.pop_back();
      history_ = all;  // what was dropped stays dropped
      request.history = std::move(all);
    }
    auto response = co_await post(request, options.deadline);
    if (!response) co_return unexpected{response.error()};
    if (!request.previous_response_id.empty() && conversation_lost(response->status, response->body)) {
      // The server lost the conversation: start a new one with the recap in front of this turn.
      ++restarts_;
      images_in_chain_ = 0;
      request.previous_response_id.clear();
      request.input.insert(request.input.begin(),
                           ContentPart::of_text("The earlier conversation was lost on the server and restarted. What "
                                                "happened so far:\n" +
                                                recap));
      response = co_await post(request, options.deadline);
      if (!response) co_return unexpected{response.error()};
    }
    auto reply = parse_responses_response(response->status, response->body);
    if (!reply) co_return reply;
    if (endpoint_.stateless) {
      if (options.window) newest_window_ = history_.size();
      ChatMessage user;
      user.role = "user";
      user.parts = std::move(request.input);
      history_.push_back(std::move(user));
      ChatMessage assistant;
      assistant.role = "assistant";
      assistant.parts.push_back(ContentPart::of_text(reply->text));
      history_.push_back(std::move(assistant));
    } else {
      last_id_ = reply->id;
      images_in_chain_ += static_cast<int>(
          std::count_if(request.input.begin(), request.input.end(), [](auto& p) { return p.is_image; }));
    }
    co_return reply;
  }
  int restarts() const noexcept { return restarts_; }
  int images_dropped() const noexcept { return images_dropped_; }
  const ClientCounters& counters() const noexcept { return counters_; }
  void observe_attempts(AttemptObserver observer) { observer_ = std::move(observer); }

 private:
  task<result<transport::HttpResponse>> post(const ResponsesRequest& request, duration deadline) {
    const transport::HttpRequest http =
        detail::json_post(endpoint_.base_url + "/v1/responses", endpoint_.api_key,
                          responses_request_body(endpoint_, request), endpoint_.timeout);
    ++counters_.calls;
    const auto on_attempt = [&](const result<transport::HttpResponse>& outcome, duration retry_in) {
      std::string unreadable;
      if (outcome && outcome->status >= 200 && outcome->status < 300)
        if (auto r = parse_responses_response(outcome->status, outcome->body); !r) unreadable = r.error().message;
      detail::count_attempt(counters_, observer_, http.url, outcome, retry_in, std::move(unreadable));
    };
    co_return co_await transport::send_with_retries(http_, http, clock_, retry_, rng_, nullptr, deadline, on_attempt);
  }
  static constexpr std::size_t no_window = static_cast<std::size_t>(-1);

  transport::HttpClient& http_;
  Clock& clock_;
  ResponsesEndpoint endpoint_;
  std::string instructions_;
  transport::RetryOptions retry_;
  std::mt19937_64 rng_;
  std::int64_t restart_tokens_;
  int max_output_tokens_;
  std::int64_t last_input_tokens_ = 0;
  std::string last_id_;
  std::vector<ChatMessage> history_;  // the stateless mode's conversation
  std::size_t newest_window_ = no_window;
  int images_in_chain_ = 0;  // images the stored conversation holds on the server
  int restarts_ = 0;
  int images_dropped_ = 0;
  ClientCounters counters_;
  AttemptObserver observer_;
};

}  // namespace spotter::vlm
