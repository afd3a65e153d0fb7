// The Responses API client against a loopback server that keeps conversations server-side: the exact body,
// the response reader, continuation with previous_response_id, and the visible restart when the server lost it.
#include "spotter/backends/vlm/responses.hpp"

#include <asio/io_context.hpp>
#include <catch2/catch.hpp>
#include <map>
#include <mutex>

#include "spotter/runtime/run.hpp"
#include "vlm/clock_double.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::vlm;
using namespace spotter::transport;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {
// Keeps each response's chain length; answers "turn N" where N is the length of the chain so far.
struct StatefulResponsesServer {
  StatefulResponsesServer()
      : server([this](const ServerRequest& request) {
          std::lock_guard lock(mutex);
          ServerReply r;
          auto body = json::parse(request.body, json::Limits{16u << 20, 32});
          int turn = 1;
          if (const auto* previous = body->find("previous_response_id")) {
            auto it = chains.find(previous->string());
            if (it == chains.end()) {
              r.status = 400;
              r.body =
                  R"({"error":{"message":"Previous response with id not found.","code":"previous_response_not_found"}})";
              return r;
            }
            turn = it->second + 1;
          }
          const std::string id = "resp_" + std::to_string(++next_id);
          chains[id] = turn;
          r.body = fmt::format(
              R"({{"id":"{}","status":"completed","output":[{{"type":"reasoning","summary":[]}},{{"type":"message","content":[{{"type":"output_text","text":"turn {}"}}]}}],"usage":{{"input_tokens":900,"input_tokens_details":{{"cached_tokens":512}},"output_tokens":40,"output_tokens_details":{{"reasoning_tokens":25}},"total_tokens":940}}}})",
              id, turn);
          return r;
        }) {}
  void forget() {
    std::lock_guard lock(mutex);
    chains.clear();
  }
  std::mutex mutex;
  std::map<std::string, int> chains;
  int next_id = 0;
  LoopbackServer server;
};

}  // namespace

TEST_CASE("the Responses request body is exactly what is sent", "[vlm][responses]") {
  ResponsesEndpoint endpoint{"https://api.openai.com", "gpt-5", "", "medium"};
  ResponsesRequest request;
  request.instructions = "You supervise a robot.";
  request.input.push_back(ContentPart::of_text("window 3"));
  request.input.push_back(ContentPart::of_image("data:image/jpeg;base64,/9j/"));
  request.previous_response_id = "resp_1";
  request.schema_json = R"({"type":"object"})";
  request.schema_name = "decision";
  CHECK(
      responses_request_body(endpoint, request) ==
      R"({"model":"gpt-5","instructions":"You supervise a robot.","input":[{"role":"user","content":[{"type":"input_text","text":"window 3"},{"type":"input_image","image_url":"data:image/jpeg;base64,/9j/","detail":"auto"}]}],"previous_response_id":"resp_1","reasoning":{"effort":"medium"},"text":{"format":{"type":"json_schema","name":"decision","schema":{"type":"object"},"strict":false}},"max_output_tokens":3000,"store":true})");
}

TEST_CASE("the Responses reader: text, usage with cached and reasoning tokens, and unfinished responses",
          "[vlm][responses]") {
  auto ok = parse_responses_response(
      200,
      R"({"id":"resp_9","status":"completed","output":[{"type":"message","content":[{"type":"output_text","text":"{\"verdict\":\"ok\"}"}]}],"usage":{"input_tokens":10,"input_tokens_details":{"cached_tokens":4},"output_tokens":7,"output_tokens_details":{"reasoning_tokens":3}}})");
  REQUIRE(ok);
  CHECK(ok->id == "resp_9");
  CHECK(ok->text == R"({"verdict":"ok"})");
  CHECK(ok->usage == Usage{10, 7, 4, 3});
  CHECK(parse_responses_response(
            200, R"({"id":"r","status":"incomplete","incomplete_details":{"reason":"max_output_tokens"}})")
            .error()
            .message == "the response is incomplete: max_output_tokens");
  CHECK(
      parse_responses_response(200, R"({"id":"r","status":"failed","error":{"code":"server_error","message":"boom"}})")
          .error()
          .code == errc::unavailable);
  CHECK(parse_responses_response(401, R"({"error":{"message":"Incorrect API key provided"}})").error().message ==
        "HTTP 401: Incorrect API key provided");
}

TEST_CASE("a conversation continues server-side, and restarts visibly when the server lost it", "[vlm][responses]") {
  StatefulResponsesServer state;
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  ResponsesConversation<spotter::testing::ManualClockDouble> conversation(
      http, clock, ResponsesEndpoint{state.server.url(), "gpt-5", "", "medium"}, "BRIEFING");
  auto turn = [&](const std::string& text) {
    std::vector<ContentPart> input;
    input.push_back(ContentPart::of_text(text));
    auto reply = run_to_completion(clock, conversation.send(input, "- decision: ok (fine)\n", "", ""));
    REQUIRE(reply);
    REQUIRE(*reply);
    return (*reply)->text;
  };
  CHECK(turn("first") == "turn 1");
  CHECK(turn("second") == "turn 2");
  CHECK(turn("third") == "turn 3");
  auto sent = state.server.received();
  CHECK(sent[0].body.find("previous_response_id") == std::string::npos);
  CHECK_THAT(sent[1].body, Catch::Contains(R"("previous_response_id":"resp_1")"));
  CHECK_THAT(sent[2].body, Catch::Contains(R"("instructions":"BRIEFING")"));  // sent every time
  state.forget();
  CHECK(turn("fourth") == "turn 1");  // a new conversation
  CHECK(conversation.restarts() == 1);
  sent = state.server.received();
  REQUIRE(sent.size() == 5);
  CHECK(sent[4].body.find("previous_response_id") == std::string::npos);
  CHECK_THAT(sent[4].body, Catch::Contains("The earlier conversation was lost on the server and restarted"));
  CHECK_THAT(sent[4].body, Catch::Contains("- decision: ok (fine)"));
  CHECK(turn("fifth") == "turn 2");
}
