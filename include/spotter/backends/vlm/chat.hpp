#pragma once
// The chat-completions client (vLLM, llama.cpp server, Ollama): text and image parts, temperature and max
// tokens always sent, thinking switched off per backend, structured output with response_format json_schema,
// usage with cached prompt tokens when reported. The request body is built by one function (golden-tested),
// the response read by another; the client retries on the episode's clock.
#include <fmt/format.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/vlm/replicas.hpp"
#include "spotter/backends/vlm/thinking.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/core/usage.hpp"
#include "spotter/transport/retry.hpp"
#include "spotter/transport/url.hpp"

namespace spotter::vlm {

struct ChatEndpoint {
  std::string base_url;  // e.g. http://127.0.0.1:8000 (without /v1)
  std::string model;
  std::string api_key;  // empty: no Authorization header; never logged
  ThinkingOff thinking = ThinkingOff::chat_template_kwargs;
  duration timeout = std::chrono::seconds(120);
  int max_images = 4;  // images per prompt the server takes (vLLM's --limit-mm-per-prompt); never exceeded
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

/// Keeps a conversation within a server's image limit: images are dropped from the oldest messages first (each
/// replaced by a line of text saying so, the text kept); the last message's images are never dropped, nor those of
/// message `pinned` (the newest window) unless the limit leaves no room for them. An error when the last message
/// alone has more images than the limit: the caller sends nothing.
inline result<int> fit_images(std::vector<ChatMessage>& messages, int max_images,
                              std::size_t pinned = static_cast<std::size_t>(-1)) {
  const auto images_in = [](const ChatMessage& m) {
    return static_cast<int>(std::count_if(m.parts.begin(), m.parts.end(), [](const auto& p) { return p.is_image; }));
  };
  int total = 0;
  for (const auto& m : messages) total += images_in(m);
  const int newest = messages.empty() ? 0 : images_in(messages.back());
  if (newest > max_images)
    return fail(errc::invalid_input,
                fmt::format("the turn has {} images and the server takes at most {} per prompt", newest, max_images));
  int dropped = 0;
  for (int pass = 0; pass < 2 && total > max_images; ++pass)  // the pinned window only in the second pass
    for (std::size_t i = 0; i + 1 < messages.size() && total > max_images; ++i) {
      if (i == pinned && pass == 0) continue;
      for (auto& part : messages[i].parts)
        if (part.is_image && total > max_images) {
          part = ContentPart::of_text("[image omitted: the server's image limit per prompt]");
          --total;
          ++dropped;
        }
    }
  return dropped;
}

/// How one judge turn is sent.
struct TurnOptions {
  bool window = false;                  // the turn shows a window (kept over older images)
  duration deadline = duration::max();  // clock time by which the turn must be answered, retries included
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
  std::string content;                 // the answer: the message content without <think> blocks
  std::string reasoning;               // the reasoning field, or the <think> blocks of the content
  bool answer_from_reasoning = false;  // content was empty: the answer is read from the reasoning (a fallback)
  std::string finish_reason;
  Usage usage;
  bool cached_reported = false;  // whether the server reported cached prompt tokens at all
};

/// Splits a reasoning model's text into the answer and its thinking: every <think>...</think> block is thinking,
/// so is everything before a </think> that has no opening tag (chat templates that open the block in the prompt)
/// and everything after an opening tag that is never closed (a reply cut inside its thinking).
inline std::string strip_thinking(std::string_view text, std::string* thinking = nullptr) {
  constexpr std::string_view open = "<think>", close = "</think>";
  std::string answer;
  const auto keep_thought = [&](std::string_view t) {
    if (thinking != nullptr) *thinking += t;
  };
  const auto first_open = text.find(open), first_close = text.find(close);
  if (first_close != std::string_view::npos && first_close < first_open) {
    keep_thought(text.substr(0, first_close));
    text.remove_prefix(first_close + close.size());
  }
  for (;;) {
    const auto at = text.find(open);
    answer += text.substr(0, at);
    if (at == std::string_view::npos) break;
    const auto end = text.find(close, at);
    keep_thought(text.substr(at + open.size(), end == std::string_view::npos ? end : end - at - open.size()));
    if (end == std::string_view::npos) break;
    text.remove_prefix(end + close.size());
  }
  const auto first = answer.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return {};
  return answer.substr(first, answer.find_last_not_of(" \t\r\n") - first + 1);
}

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
/// The server's own error message: {"error":{"message":...}} (OpenAI, newer vLLM), {"error":"..."}, or a top-level
/// "message" (older vLLM's {"object":"error","message":...}), if the body has one.
inline std::string server_message(std::string_view body) {
  json::Limits limits;
  limits.max_bytes = 64u << 10;
  auto parsed = json::parse(body.substr(0, limits.max_bytes), limits);
  if (!parsed || !parsed->is_object()) return {};
  if (const json::Value* error = parsed->find("error")) {
    if (error->is_string()) return printable_excerpt(error->string(), 500);
    if (const auto* m = string_at(error, "message")) return printable_excerpt(m->string(), 500);
  }
  if (const auto* m = string_at(&*parsed, "message")) return printable_excerpt(m->string(), 500);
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
  if (!parsed) return fail(errc::invalid_reply, "the response is not JSON: " + parsed.error().message);
  return parsed;
}

/// A JSON POST to a model server; the key goes only into the Authorization header.
inline transport::HttpRequest json_post(std::string url, const std::string& api_key, std::string body,
                                        duration timeout) {
  transport::HttpRequest http;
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
  if (!parsed) return unexpected{parsed.error()};
  const json::Value* choices = parsed->find("choices");
  if (choices == nullptr || !choices->is_array() || choices->array().empty())
    return fail(errc::invalid_reply, "the response has no choices");
  const json::Value& choice = choices->array().front();
  const json::Value* message = choice.find("message");
  const json::Value* content = detail::string_at(message, "content");
  ChatReply reply;
  if (content != nullptr) reply.content = strip_thinking(content->string(), &reply.reasoning);
  for (const char* key : {"reasoning_content", "reasoning"})
    if (const auto* r = detail::string_at(message, key); r != nullptr && !r->string().empty()) {
      reply.reasoning = r->string() + reply.reasoning;
      break;
    }
  if (reply.content.empty() && !reply.reasoning.empty()) {
    // vLLM with a reasoning parser puts a model's whole answer there when the template's thinking is off.
    reply.content = strip_thinking(reply.reasoning);
    if (reply.content.empty()) reply.content = reply.reasoning;
    reply.answer_from_reasoning = true;
  }
  if (reply.content.empty())
    return fail(errc::invalid_reply, "the response's first choice has no message content (nor reasoning)");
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

/// One HTTP attempt to a model server, as the trace records it.
struct AttemptRecord {
  std::string url;         // redacted
  long status = 0;         // 0: no HTTP status (a transport error)
  std::string error;       // what went wrong (transport, the server's message, an unreadable body); empty: fine
  duration retry_in{};     // the delay before the next attempt (zero: none follows)
  Usage usage;             // the tokens the body reported, also of a reply that was then refused
  bool cancelled = false;  // abandoned by its caller (the episode ended or was cancelled): not the server's failure
};
/// Receives every attempt (e.g. to put it into the episode's trace). Called on the io_context thread.
using AttemptObserver = std::function<void(const AttemptRecord&)>;

/// What a client has done so far: every call and attempt, and the tokens of all of them (failed and retried ones
/// included), as the servers counted them.
struct ClientCounters {
  int calls = 0;
  int attempts = 0;
  int failed_attempts = 0;
  int truncated_replies = 0;  // finish_reason "length": retried once with twice the room
  Usage usage;
};

namespace detail {
/// The usage a model server reported in a body (chat: prompt/completion tokens; Responses: input/output tokens).
inline Usage reported_usage(std::string_view body) {
  Usage u;
  json::Limits limits;
  limits.max_bytes = 16u << 20;
  auto parsed = json::parse(body, limits);
  if (!parsed || !parsed->is_object()) return u;
  const json::Value* usage = parsed->find("usage");
  u.input_tokens = count_at(usage, "prompt_tokens") + count_at(usage, "input_tokens");
  u.output_tokens = count_at(usage, "completion_tokens") + count_at(usage, "output_tokens");
  const json::Value* usage_or_null = usage != nullptr && usage->is_object() ? usage : nullptr;
  for (const char* key : {"prompt_tokens_details", "input_tokens_details"})
    if (usage_or_null != nullptr) u.cached_tokens += count_at(usage_or_null->find(key), "cached_tokens");
  if (usage_or_null != nullptr)
    u.reasoning_tokens = count_at(usage_or_null->find("output_tokens_details"), "reasoning_tokens");
  return u;
}

/// Counts an attempt and tells the observer; returns its record.
inline AttemptRecord count_attempt(ClientCounters& counters, const AttemptObserver& observer, std::string url,
                                   const result<transport::HttpResponse>& outcome, duration retry_in,
                                   std::string error = {}) {
  AttemptRecord record;
  record.url = transport::redact_url(url);
  record.retry_in = retry_in;
  if (!outcome) {
    record.error = outcome.error().message;
    record.cancelled = outcome.error().code == errc::cancelled;
  } else {
    record.status = outcome->status;
    if (outcome->status < 200 || outcome->status >= 300) {
      const std::string message = server_message(outcome->body);
      record.error = fmt::format("HTTP {}{}{}", outcome->status, message.empty() ? "" : ": ", message);
    }
    record.usage = reported_usage(outcome->body);
  }
  if (record.error.empty()) record.error = std::move(error);
  ++counters.attempts;
  if (!record.error.empty() && !record.cancelled) ++counters.failed_attempts;
  counters.usage += record.usage;
  if (observer) observer(record);
  return record;
}
}  // namespace detail

/// A chat-completions endpoint on an HttpClient, with retries on the episode's clock. With a replica pool, each
/// call goes to its session's home replica and fails over to the next one on a transport error or a 5xx; every
/// attempt counts in the replica's health (a 4xx, a redirect or an unreadable 200 as a failure). A reply cut at
/// max_tokens (finish_reason "length") is asked again once with twice the room, then is an error that says so.
template <class Clock>
class ChatClient {
 public:
  ChatClient(transport::HttpClient& http, Clock& clock, ChatEndpoint endpoint, transport::RetryOptions retry = {},
             std::uint64_t seed = 1, ReplicaPool* replicas = nullptr)
      : http_(http), clock_(clock), endpoint_(std::move(endpoint)), retry_(retry), rng_(seed), replicas_(replicas) {}

  /// `deadline` (clock time) bounds the call: retries, failovers and the truncation retry included.
  task<result<ChatReply>> complete(ChatRequest request, std::string_view session = {},
                                   duration deadline = duration::max()) {
    ++counters_.calls;
    const int max_tokens = request.max_tokens;
    for (int truncations = 0;; ++truncations) {
      auto reply = co_await complete_once(request, session, deadline);
      if (!reply || reply->finish_reason != "length") co_return reply;
      ++counters_.truncated_replies;
      if (truncations == 1)
        co_return fail(errc::invalid_reply,
                       fmt::format("the reply was cut off at max_tokens (finish_reason \"length\"): at {}, and again "
                                   "at {}; raise max_tokens",
                                   max_tokens, request.max_tokens));
      request.max_tokens = max_tokens * 2;
    }
  }
  const ChatEndpoint& endpoint() const noexcept { return endpoint_; }
  /// How many attempts the last call took, and the delays between them.
  const ClientCounters& counters() const noexcept { return counters_; }
  void observe_attempts(AttemptObserver observer) { observer_ = std::move(observer); }

 private:
  task<result<ChatReply>> complete_once(const ChatRequest& request, std::string_view session, duration deadline) {
    transport::HttpRequest http =
        detail::json_post("", endpoint_.api_key, chat_request_body(endpoint_, request), endpoint_.timeout);
    if (replicas_ == nullptr) {
      http.url = endpoint_.base_url + "/v1/chat/completions";
      const auto on_attempt = [&](const result<transport::HttpResponse>& outcome, duration retry_in) {
        detail::count_attempt(counters_, observer_, http.url, outcome, retry_in, unreadable(outcome));
      };  // named, not a temporary inside co_await (PITFALLS: g++ 12)
      auto response =
          co_await transport::send_with_retries(http_, http, clock_, retry_, rng_, nullptr, deadline, on_attempt);
      if (!response) co_return unexpected{response.error()};
      co_return parse_chat_response(response->status, response->body);
    }
    const std::vector<std::size_t> order = replicas_->route(session, clock_.now());
    std::string failures;
    for (std::size_t k = 0; k < order.size(); ++k) {
      http.url = replicas_->base_url(order[k]) + "/v1/chat/completions";
      const auto on_attempt = [&](const result<transport::HttpResponse>& outcome, duration retry_in) {
        auto record = detail::count_attempt(counters_, observer_, http.url, outcome, retry_in, unreadable(outcome));
        if (!record.cancelled)  // abandoned by its caller: says nothing of the replica's health
          replicas_->report(order[k], record.error.empty(), clock_.now(), k > 0,
                            ReplicaPool::client_error(record.status));
      };
      auto response =
          co_await transport::send_with_retries(http_, http, clock_, retry_, rng_, nullptr, deadline, on_attempt);
      if (!response && response.error().code == errc::cancelled) co_return unexpected{response.error()};
      const bool server_down = !response || response->status >= 500 || response->status == 429;
      if (!server_down) co_return parse_chat_response(response->status, response->body);
      if (!response && response.error().code == errc::timeout && deadline != duration::max() &&
          clock_.now() >= deadline)
        co_return unexpected{response.error()};  // the call's time is up: no failover
      failures += fmt::format("{}{}: {}", failures.empty() ? "" : "; ", replicas_->display_url(order[k]),
                              response ? fmt::format("HTTP {}", response->status) : response.error().message);
    }
    co_return fail(errc::unavailable, "every replica failed: " + failures);
  }
  // A 2xx whose body is not a readable reply is a failed attempt too (in the counters and the replica's health).
  static std::string unreadable(const result<transport::HttpResponse>& outcome) {
    if (!outcome || outcome->status < 200 || outcome->status >= 300) return {};
    auto reply = parse_chat_response(outcome->status, outcome->body);
    return reply ? std::string() : reply.error().message;
  }

  transport::HttpClient& http_;
  Clock& clock_;
  ChatEndpoint endpoint_;
  transport::RetryOptions retry_;
  std::mt19937_64 rng_;
  ReplicaPool* replicas_;
  ClientCounters counters_;
  AttemptObserver observer_;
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
