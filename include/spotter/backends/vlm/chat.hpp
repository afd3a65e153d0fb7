#pragma once
// The chat-completions client (vLLM, llama.cpp server, Ollama): text and image parts, temperature and max
// tokens always sent, thinking switched off per backend, structured output with response_format json_schema,
// usage with cached prompt tokens when reported. The request body is built by one function (golden-tested),
// the response read by another; the client retries on the episode's clock.
#include <fmt/format.h>

#include <cstdio>
#include <cstdlib>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/vlm/replicas.hpp"
#include "spotter/backends/vlm/retry.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/core/usage.hpp"

namespace spotter::vlm {

/// How a backend is told not to think (Qwen3 and other reasoning models).
enum class ThinkingOff {
  chat_template_kwargs,   // vLLM, llama.cpp: "chat_template_kwargs": {"enable_thinking": false}
  reasoning_effort_none,  // Ollama: "reasoning_effort": "none"
  not_sent,               // a model without a thinking mode
};
}  // namespace spotter::vlm
template <>
struct spotter::enum_names<spotter::vlm::ThinkingOff> {  // as a config names them
  static constexpr std::array<std::string_view, 3> names{"chat_template_kwargs", "reasoning_effort_none", "none"};
};
static_assert(spotter::names_every_enumerator(spotter::vlm::ThinkingOff::not_sent));
namespace spotter::vlm {

struct ChatEndpoint {
  std::string base_url;  // e.g. http://127.0.0.1:8000 (without /v1)
  std::string model;
  std::string api_key;  // empty: no Authorization header; never logged
  ThinkingOff thinking = ThinkingOff::chat_template_kwargs;
  duration timeout = std::chrono::seconds(120);
};

struct ContentPart {
  bool is_image = false;
  std::string text;       // text part
  std::string image_url;  // image part: a data URL (JPEG or PNG) or an http(s) URL
  static ContentPart of_text(std::string t) { return {false, std::move(t), {}}; }
  static ContentPart of_image(std::string url) { return {true, {}, std::move(url)}; }
};

struct ChatMessage {
  std::string role;  // system, user, assistant
  std::vector<ContentPart> parts;
};

struct ChatRequest {
  std::vector<ChatMessage> messages;
  double temperature = 0.0;
  int max_tokens = 120;
  std::string schema_name;  // with schema_json: structured output
  std::string schema_json;  // a JSON Schema, as JSON text
};

/// One judge turn's answer, whichever API carried it.
struct TurnReply {
  std::string text;
  Usage usage;
};

/// What a judge conversation says after a restart, in front of the next turn: visibly, never silently.
inline std::string restart_note(const std::string& recap) {
  return "The conversation was restarted to stay within the context budget. What happened so far:\n" + recap;
}

struct ChatReply {
  std::string content;
  std::string reasoning;  // when the server returned reasoning text
  std::string finish_reason;
  Usage usage;
  bool cached_reported = false;  // whether the server reported cached prompt tokens at all
};

/// The exact JSON body of a request (key order fixed, so that a change in what is sent shows in a diff).
inline std::string chat_request_body(const ChatEndpoint& endpoint, const ChatRequest& request) {
  std::string out = "{\"model\":";
  append_json_string(out, endpoint.model);
  out += ",\"messages\":[";
  for (std::size_t m = 0; m < request.messages.size(); ++m) {
    const ChatMessage& message = request.messages[m];
    out += m ? ",{\"role\":" : "{\"role\":";
    append_json_string(out, message.role);
    out += ",\"content\":[";
    for (std::size_t p = 0; p < message.parts.size(); ++p) {
      const ContentPart& part = message.parts[p];
      if (p) out += ',';
      if (part.is_image) {
        out += "{\"type\":\"image_url\",\"image_url\":{\"url\":";
        append_json_string(out, part.image_url);
        out += "}}";
      } else {
        out += "{\"type\":\"text\",\"text\":";
        append_json_string(out, part.text);
        out += '}';
      }
    }
    out += "]}";
  }
  out +=
      fmt::format("],\"temperature\":{},\"max_tokens\":{},\"stream\":false", request.temperature, request.max_tokens);
  if (endpoint.thinking == ThinkingOff::chat_template_kwargs)
    out += ",\"chat_template_kwargs\":{\"enable_thinking\":false}";
  else if (endpoint.thinking == ThinkingOff::reasoning_effort_none)
    out += ",\"reasoning_effort\":\"none\"";
  if (!request.schema_json.empty()) {
    out += ",\"response_format\":{\"type\":\"json_schema\",\"json_schema\":{\"name\":";
    append_json_string(out, request.schema_name.empty() ? "reply" : request.schema_name);
    out += ",\"schema\":" + request.schema_json + "}}";
  }
  out += '}';
  return out;
}

namespace detail {
inline std::int64_t count_at(const json::Value* object, std::string_view key) {
  const json::Value* v = object == nullptr ? nullptr : object->find(key);
  return v != nullptr && v->is_number() && v->number() >= 0 ? static_cast<std::int64_t>(v->number()) : 0;
}
inline const json::Value* string_at(const json::Value* object, std::string_view key) {
  const json::Value* v = object == nullptr ? nullptr : object->find(key);
  return v != nullptr && v->is_string() ? v : nullptr;
}
/// The server's own error message ({"error":{"message":...}} or {"error":"..."}), if the body has one.
inline std::string server_message(std::string_view body) {
  json::Limits limits;
  limits.max_bytes = 64u << 10;
  auto parsed = json::parse(body.substr(0, limits.max_bytes), limits);
  if (!parsed) return {};
  const json::Value* error = parsed->find("error");
  if (error == nullptr) return {};
  if (error->is_string()) return printable_excerpt(error->string(), 500);
  if (const auto* m = string_at(error, "message")) return printable_excerpt(m->string(), 500);
  return {};
}
/// A model server's 2xx body parsed as JSON; otherwise the HTTP status with the server's message (5xx and 429
/// are `unavailable`), or "not JSON".
inline result<json::Value> ok_json_body(long status, std::string_view body) {
  if (status < 200 || status >= 300) {
    const std::string message = server_message(body);
    return fail(status >= 500 || status == 429 ? errc::unavailable : errc::invalid_input,
                fmt::format("HTTP {}{}{}", status, message.empty() ? "" : ": ", message));
  }
  json::Limits limits;
  limits.max_bytes = 16u << 20;
  auto parsed = json::parse(body, limits);
  if (!parsed) return fail(errc::invalid_reply, "the response is not JSON: " + parsed.error_value().message);
  return parsed;
}

/// A JSON POST to a model server; the key goes only into the Authorization header.
inline HttpRequest json_post(std::string url, const std::string& api_key, std::string body, duration timeout) {
  HttpRequest http;
  http.url = std::move(url);
  http.headers.emplace_back("content-type", "application/json");
  if (!api_key.empty()) http.headers.emplace_back("authorization", "Bearer " + api_key);
  http.body = std::move(body);
  http.timeout = timeout;
  return http;
}
}  // namespace detail

/// Reads a chat-completions response. A non-2xx status is an error carrying the server's message.
inline result<ChatReply> parse_chat_response(long status, std::string_view body) {
  auto parsed = detail::ok_json_body(status, body);
  if (!parsed) return unexpected{parsed.error_value()};
  const json::Value* choices = parsed->find("choices");
  if (choices == nullptr || !choices->is_array() || choices->array().empty())
    return fail(errc::invalid_reply, "the response has no choices");
  const json::Value& choice = choices->array().front();
  const json::Value* message = choice.find("message");
  const json::Value* content = detail::string_at(message, "content");
  if (content == nullptr) return fail(errc::invalid_reply, "the response's first choice has no message content");
  ChatReply reply;
  reply.content = content->string();
  for (const char* key : {"reasoning", "reasoning_content"})
    if (const auto* r = detail::string_at(message, key)) {
      reply.reasoning = r->string();
      break;
    }
  if (const auto* f = detail::string_at(&choice, "finish_reason")) reply.finish_reason = f->string();
  const json::Value* usage = parsed->find("usage");
  reply.usage.input_tokens = detail::count_at(usage, "prompt_tokens");
  reply.usage.output_tokens = detail::count_at(usage, "completion_tokens");
  const json::Value* details = usage == nullptr ? nullptr : usage->find("prompt_tokens_details");
  if (details != nullptr && details->find("cached_tokens") != nullptr) {
    reply.cached_reported = true;
    reply.usage.cached_tokens = detail::count_at(details, "cached_tokens");
  }
  return reply;
}

/// A chat-completions endpoint on an HttpClient, with retries on the episode's clock. With a replica pool, each
/// call goes to its session's home replica and fails over to the next one on a transport error or a 5xx.
template <class Clock>
class ChatClient {
 public:
  ChatClient(HttpClient& http, Clock& clock, ChatEndpoint endpoint, RetryOptions retry = {}, std::uint64_t seed = 1,
             ReplicaPool* replicas = nullptr)
      : http_(http), clock_(clock), endpoint_(std::move(endpoint)), retry_(retry), rng_(seed), replicas_(replicas) {}

  task<result<ChatReply>> complete(const ChatRequest& request, std::string_view session = {}) {
    HttpRequest http =
        detail::json_post("", endpoint_.api_key, chat_request_body(endpoint_, request), endpoint_.timeout);
    last_attempts_ = {};
    if (replicas_ == nullptr) {
      http.url = endpoint_.base_url + "/v1/chat/completions";
      auto response = co_await send_with_retries(http_, http, clock_, retry_, rng_, &last_attempts_);
      if (!response) co_return unexpected{response.error_value()};
      co_return parse_chat_response(response->status, response->body);
    }
    const std::vector<std::size_t> order = replicas_->route(session, clock_.now());
    std::string failures;
    for (std::size_t k = 0; k < order.size(); ++k) {
      http.url = replicas_->base_url(order[k]) + "/v1/chat/completions";
      auto response = co_await send_with_retries(http_, http, clock_, retry_, rng_, &last_attempts_);
      const bool server_down = !response || response->status >= 500;
      replicas_->report(order[k], !server_down, clock_.now(), k > 0);
      if (!server_down) co_return parse_chat_response(response->status, response->body);
      failures += fmt::format("{}{}: {}", failures.empty() ? "" : "; ", replicas_->base_url(order[k]),
                              response ? fmt::format("HTTP {}", response->status) : response.error_value().message);
    }
    co_return fail(errc::unavailable, "every replica failed: " + failures);
  }
  const ChatEndpoint& endpoint() const noexcept { return endpoint_; }
  /// How many attempts the last call took, and the delays between them.
  const Attempts& last_attempts() const noexcept { return last_attempts_; }

 private:
  HttpClient& http_;
  Clock& clock_;
  ChatEndpoint endpoint_;
  RetryOptions retry_;
  std::mt19937_64 rng_;
  ReplicaPool* replicas_;
  Attempts last_attempts_;
};

/// An API key from a file (first line) or an environment variable; the key itself never appears in errors.
inline result<std::string> load_api_key(std::string_view env_var, std::string_view file_path) {
  if (!file_path.empty()) {
    std::FILE* f = std::fopen(std::string(file_path).c_str(), "rb");
    if (f == nullptr) return fail(errc::invalid_input, fmt::format("cannot read the API key file {}", file_path));
    char buffer[4096];
    const std::size_t n = std::fread(buffer, 1, sizeof buffer, f);
    std::fclose(f);
    std::string key(buffer, n);
    key = key.substr(0, key.find_first_of("\r\n"));
    if (key.empty()) return fail(errc::invalid_input, fmt::format("the API key file {} is empty", file_path));
    return key;
  }
  if (!env_var.empty())
    if (const char* v = std::getenv(std::string(env_var).c_str()); v != nullptr && *v != '\0') return std::string(v);
  return std::string();  // no key: local servers need none
}

}  // namespace spotter::vlm
