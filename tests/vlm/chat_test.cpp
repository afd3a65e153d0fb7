// The chat-completions client and the VLM screener: the exact request body, the response reader, the
// screener's reply parser, and a whole episode screened over real HTTP by a server that misbehaves.
#include "spotter/backends/vlm/chat.hpp"

#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/io_context.hpp>
#include <atomic>
#include <catch2/catch.hpp>

#include "spotter/backends/vlm/vlm_screener.hpp"
#include "spotter/spotter.hpp"
#include "spotter/testing/doubles.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::vlm;
using namespace spotter::transport;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {
std::string chat_reply(std::string_view content) {
  return std::string(
             R"({"id":"c1","object":"chat.completion","choices":[{"index":0,"message":{"role":"assistant","content":)") +
         json_string(content) +
         R"(},"finish_reason":"stop"}],"usage":{"prompt_tokens":812,"completion_tokens":14,"total_tokens":826,"prompt_tokens_details":{"cached_tokens":768}}})";
}
}  // namespace

TEST_CASE("the chat request body is exactly what is sent, per backend", "[vlm][chat]") {
  ChatEndpoint vllm{"http://127.0.0.1:8000", "Qwen/Qwen3-VL-8B-Instruct", "", ThinkingOff::chat_template_kwargs};
  ChatRequest request;
  request.temperature = 0.2;
  request.max_tokens = 3000;
  ChatMessage user;
  user.role = "user";
  user.parts.push_back(ContentPart::of_text("Is the lime \"held\"?\n"));
  user.parts.push_back(ContentPart::of_image("data:image/png;base64,iVBORw0KGgo="));
  request.messages.push_back(user);
  request.schema_name = "decision";
  request.schema_json = R"({"type":"object"})";
  CHECK(
      chat_request_body(vllm, request) ==
      R"({"model":"Qwen/Qwen3-VL-8B-Instruct","messages":[{"role":"user","content":[{"type":"text","text":"Is the lime \"held\"?\n"},{"type":"image_url","image_url":{"url":"data:image/png;base64,iVBORw0KGgo="}}]}],"temperature":0.2,"max_tokens":3000,"stream":false,"chat_template_kwargs":{"enable_thinking":false},"response_format":{"type":"json_schema","json_schema":{"name":"decision","schema":{"type":"object"}}}})");
  ChatEndpoint ollama = vllm;
  ollama.thinking = ThinkingOff::reasoning_effort_none;
  request.schema_json.clear();
  request.temperature = 0;
  request.max_tokens = 120;
  CHECK(
      chat_request_body(ollama, request) ==
      R"({"model":"Qwen/Qwen3-VL-8B-Instruct","messages":[{"role":"user","content":[{"type":"text","text":"Is the lime \"held\"?\n"},{"type":"image_url","image_url":{"url":"data:image/png;base64,iVBORw0KGgo="}}]}],"temperature":0,"max_tokens":120,"stream":false,"reasoning_effort":"none"})");
}

TEST_CASE("the chat response reader: content, reasoning, usage with cached tokens, and errors", "[vlm][chat]") {
  auto reply = parse_chat_response(200, chat_reply("RISK: 2\nWHY: fine"));
  REQUIRE(reply);
  CHECK(reply->content == "RISK: 2\nWHY: fine");
  CHECK(reply->finish_reason == "stop");
  CHECK(reply->usage.input_tokens == 812);
  CHECK(reply->usage.output_tokens == 14);
  CHECK(reply->usage.cached_tokens == 768);
  CHECK(reply->cached_reported);
  auto no_cache = parse_chat_response(
      200, R"({"choices":[{"message":{"content":"x","reasoning_content":"hm"}}],"usage":{"prompt_tokens":5}})");
  REQUIRE(no_cache);
  CHECK_FALSE(no_cache->cached_reported);  // absent means unknown, not zero
  CHECK(no_cache->reasoning == "hm");

  auto limit = parse_chat_response(
      400, R"({"error":{"message":"At most 4 image(s) may be provided in one prompt.","type":"BadRequestError"}})");
  REQUIRE_FALSE(limit);
  CHECK(limit.error().message == "HTTP 400: At most 4 image(s) may be provided in one prompt.");
  CHECK(parse_chat_response(502, "<html>bad gateway</html>").error().message == "HTTP 502");
  CHECK(parse_chat_response(200, R"({"choices":[)").error().code == errc::invalid_reply);
  CHECK(parse_chat_response(200, R"({"choices":[]})").error().message == "the response has no choices");
  CHECK(parse_chat_response(200, R"({"choices":[{"message":{"content":null}}]})").error().message ==
        "the response's first choice has no message content (nor reasoning)");
}

TEST_CASE("the screener's reply: RISK 0-10 and WHY, anything else is an error that quotes it", "[vlm][screener]") {
  auto ok = parse_screening("RISK: 7\nWHY: the gripper closed on nothing.");
  REQUIRE(ok);
  CHECK(ok->risk == 7);
  CHECK(ok->reason == "the gripper closed on nothing.");
  CHECK(parse_screening("Sure!\nRISK: 0\r\nWHY: all good\r\n")->risk == 0);
  CHECK(parse_screening("RISK: 3")->reason == "(the screener gave no reason)");
  for (const char* bad : {"RISK: 11", "RISK: banana", "RISK: 5.5", "RISK: -1", "I think it is fine", ""}) {
    auto r = parse_screening(bad);
    CHECK_FALSE(r);
    if (!r) CHECK(r.error().code == errc::invalid_reply);
  }
  CHECK_THAT(parse_screening("RISK: banana").error().message, Catch::Contains("RISK: banana"));
  // The excerpt that goes into the trace is cut on a character boundary and shows control characters escaped.
  std::string long_reply = "\x1b[2J" + std::string(197, 'a') + "\xc3\xa9\xc3\xa9 and more";
  const auto message = parse_screening(long_reply).error().message;
  CHECK(valid_utf8(message));
  CHECK(message.find('\x1b') == std::string::npos);
  CHECK_THAT(message, Catch::Contains("\\u001b[2J") && Catch::Contains("...\""));
}

TEST_CASE("telemetry: the last N chunks as rows, the window's marked, older ones summarized", "[vlm][screener]") {
  std::vector<ChunkPtr> history;
  for (int i = 1; i <= 50; ++i) {
    auto c = std::make_shared<ChunkRecord>();
    c->index = i;
    c->first_step = (i - 1) * 16;
    c->end_step = i * 16;
    ArmTelemetry a;
    a.achieved_travel_m = 0.01;
    c->arms.push_back(a);
    if (i == 10)
      c->gripper_events.push_back(GripperEvent{150, GripperEventKind::closed, 0.0, 0, Eigen::Vector3d::Zero()});
    history.push_back(c);
  }
  EpisodeView view;
  view.instruction = "pick up the lime";
  view.chunk_steps = 16;
  view.history = history;
  Window window{{history[48], history[49]}};
  const std::string text = telemetry_text(window, view, 3);
  CHECK_THAT(text, Catch::Contains("earlier chunks 1-47: travel 0.47 m, gripper closed 1 and opened 0 times"));
  CHECK_THAT(text, Catch::Contains("\n 48 | 752-768 |"));
  CHECK_THAT(text, Catch::Contains("\n*49 | 768-784 |"));
  CHECK_THAT(text, Catch::Contains("\n*50 | 784-800 |"));
  CHECK(text.find("\n 47 |") == std::string::npos);
}

TEST_CASE("an episode screened over HTTP goes on through server faults, each fault is a flag in the trace",
          "[vlm][screener]") {
  // The server answers in turn: fine, 500, truncated JSON, an unparseable risk, a reset, then fine again.
  auto calls = std::make_shared<std::atomic<int>>(0);
  LoopbackServer server([calls](const ServerRequest&) {
    ServerReply r;
    switch ((*calls)++ % 6) {
      case 0:
        r.body = chat_reply("RISK: 1\nWHY: routine");
        break;
      case 1:
        r.status = 500;
        r.body = R"({"error":{"message":"engine died"}})";
        break;
      case 2:
        r.body = R"({"choices":[{"message":{"content":"RI)";
        break;
      case 3:
        r.body = chat_reply("RISK: banana");
        break;
      case 4:
        r.body = chat_reply("RISK: 1\nWHY: x");
        r.reset = true;
        break;
      default:
        r.body = chat_reply("RISK: 0\nWHY: fine");
        break;
    }
    return r;
  });
  asio::io_context context;
  RealClock clock(context);
  HttpClient http(context.get_executor());
  RetryOptions no_retries;  // retries have their own tests (on a recording clock); none here
  no_retries.max_retries = 0;
  ChatClient<RealClock> chat(
      http, clock, ChatEndpoint{server.url(), "screener-model", "", ThinkingOff::chat_template_kwargs}, no_retries);
  asio::thread_pool pool(1);
  VlmScreener<RealClock> screener(chat, clock, pool);
  spotter::testing::ScriptedEnvironment env(clock, 1e9);  // chunks take nanoseconds
  spotter::testing::ScriptedPolicy policy(clock, 32, 16);
  spotter::testing::ScriptedJudge judge(clock);
  spotter::testing::ScriptedRepairExecutor repairer(clock, 10, 1e9);
  auto config = make_config({.task_id = "PickLimeToPlate", .instruction = "pick up the lime", .step_budget = 16 * 16});
  Trace trace;
  auto never = [] { return false; };
  auto result = run_to_completion(
      clock, run_episode(clock, Robot{env, policy}, Supervision{screener, judge, repairer}, never, config, trace));
  REQUIRE(result);
  CHECK(result->end_reason == EndReason::budget_spent);  // the episode went on to its budget
  CHECK(server.requests() >= 6);
  std::string details;
  int flags = 0;
  for (const auto& e : trace.events()) {
    if (e.kind == EventKind::screening && e.risk >= 0) details += "risk " + std::to_string(e.risk) + ": ";
    if (e.kind == EventKind::screening || e.kind == EventKind::screener_failure) details += e.detail + "\n";
    flags += e.kind == EventKind::flag ? 1 : 0;
  }
  INFO(details);
  CHECK(flags >= 4);
  CHECK_THAT(details, Catch::Contains("HTTP 500: engine died"));
  CHECK_THAT(details, Catch::Contains("not JSON"));
  CHECK_THAT(details, Catch::Contains("RISK must be an integer"));
  CHECK_THAT(details, Catch::Contains("risk 1: routine"));
  CHECK_THAT(details, Catch::Contains("failed: unavailable: POST http://127.0.0.1"));  // the reset
  // What was sent: temperature 0, 120 tokens, thinking off, the montage as a JPEG data URL.
  const auto sent = server.received().front().body;
  auto body = json::parse(sent, json::Limits{16u << 20, 32});
  REQUIRE(body);
  CHECK(body->find("temperature")->number() == 0);
  CHECK(body->find("max_tokens")->number() == 120);
  CHECK(body->find("chat_template_kwargs") != nullptr);
  CHECK_THAT(sent, Catch::Contains("data:image/jpeg;base64,") || !Catch::Contains("image_url"));
  CHECK_THAT(sent, Catch::Contains("chunk length in use: 16 steps"));
}
