// The VLM backends against loopback servers that behave like real deployments: vLLM's image limit per prompt,
// reasoning output (<think> blocks, null content with reasoning_content, finish_reason "length"), vLLM's way of
// losing a Responses conversation, credentials and tokens in URLs, and the accounting of every attempt and token
// against the server's own counts.
#include <asio/io_context.hpp>
#include <atomic>
#include <catch2/catch.hpp>
#include <mutex>
#include <set>

#include "co_test.hpp"
#include "spotter/backends/vlm/montage_labels.hpp"
#include "spotter/backends/vlm/vlm_judge.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/transport/url.hpp"
#include "vlm/clock_double.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::vlm;
using namespace spotter::transport;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {
int count_of(std::string_view text, std::string_view what) {
  int n = 0;
  for (auto at = text.find(what); at != std::string_view::npos; at = text.find(what, at + what.size())) ++n;
  return n;
}

std::string chat_body(std::string_view content, std::string_view finish = "stop", int prompt_tokens = 100,
                      int completion_tokens = 10, std::string_view extra_message_fields = "") {
  return fmt::format(
      R"({{"choices":[{{"index":0,"message":{{"role":"assistant","content":{}{}}},"finish_reason":"{}"}}],"usage":{{"prompt_tokens":{},"completion_tokens":{}}}}})",
      content == "null" ? std::string("null") : json_string(content), extra_message_fields, finish, prompt_tokens,
      completion_tokens);
}

/// TEST DOUBLE of vLLM served with --limit-mm-per-prompt '{"image": 4}': a prompt with more images is refused
/// with vLLM's 400; it counts what it refused and the tokens it reported.
struct ImageLimitedServer {
  explicit ImageLimitedServer(std::function<std::string(int call)> content)
      : server([this, content = std::move(content)](const ServerRequest& r) {
          ServerReply reply;
          const int images = count_of(r.body, R"("type":"image_url")");
          std::lock_guard lock(mutex);
          most_images = std::max(most_images, images);
          if (images > 4) {
            ++refused;
            reply.status = 400;
            reply.body =
                R"({"object":"error","message":"At most 4 image(s) may be provided in one prompt.","type":"BadRequestError","param":null,"code":400})";
            return reply;
          }
          ++answered;
          prompt_tokens += 1000;
          completion_tokens += 40;
          reply.body = chat_body(content(answered), "stop", 1000, 40);
          return reply;
        }) {}
  std::mutex mutex;
  int refused = 0, answered = 0, most_images = 0;
  std::int64_t prompt_tokens = 0, completion_tokens = 0;
  LoopbackServer server;
};

JudgeInput window_input(int chunk_index) {
  JudgeInput in;
  in.trigger = "two consecutive flagged checks";
  in.episode.instruction = "pick up the lime";
  in.episode.chunk_steps = 16;
  auto chunk = std::make_shared<ChunkRecord>();
  chunk->index = chunk_index;
  chunk->arms.push_back(ArmTelemetry{});
  Frame frame;
  auto pixels = std::make_shared<std::uint8_t[]>(16 * 16 * 3);
  frame.images.push_back(NamedImage{"left", Image{16, 16, pixels}});
  chunk->frames.push_back(frame);
  in.window.chunks.push_back(chunk);
  return in;
}

ReviewInput review_input(int segment) {
  ReviewInput in;
  in.segment_index = segment;
  auto pixels = std::make_shared<std::uint8_t[]>(16 * 16 * 3);
  in.checkpoint.images.push_back(NamedImage{"left", Image{16, 16, pixels}});
  return in;
}

const std::string intervene =
    R"({"verdict":"intervene","diagnosis":"missed grasp","expectation":"the lime is lifted","plan":[{"op":"set_gripper","command":"open"},{"op":"lift","height_m":0.05}]})";
}  // namespace

TEST_CASE("reasoning output: <think> blocks are not the answer, reasoning_content is a labelled fallback",
          "[vlm][serving]") {
  std::string thought;
  CHECK(strip_thinking("<think>RISK: 0 looks fine?</think>\nRISK: 8\nWHY: closed on nothing", &thought) ==
        "RISK: 8\nWHY: closed on nothing");
  CHECK(thought == "RISK: 0 looks fine?");
  CHECK(strip_thinking("the template opened it</think>answer") == "answer");  // no opening tag
  CHECK(strip_thinking("answer <think>cut off inside the thinking") == "answer");
  CHECK(strip_thinking("a<think>x</think>b<think>y</think>c") == "abc");

  // The screener takes the answer's last well-formed RISK line, never one inside the thinking.
  CHECK(parse_screening("<think>RISK: 0</think>RISK: 9\nWHY: dropped")->risk == 9);
  CHECK(parse_screening("First guess RISK: 2, on reflection:\nRISK: 7\nWHY: no object between the fingers")->risk == 7);
  CHECK(parse_screening("RISK: 3\nWHY: early\nRISK: 6\nWHY: late")->reason == "late");
  CHECK(parse_screening("**RISK: 4**\nWHY: bold")->risk == 4);
  CHECK_FALSE(parse_screening("<think>RISK: 5\nWHY: only thinking</think>"));

  // The judge's JSON is the answer's, not the one inside the thinking.
  auto reply = parse_chat_response(
      200,
      chat_body(R"(<think>{"verdict":"giveup","diagnosis":"hopeless"}</think>{"verdict":"ok","diagnosis":"fine"})"));
  REQUIRE(reply);
  auto decision = parse_decision(reply->content, JudgeMode::decision, PlanRules{});
  REQUIRE(decision);
  CHECK(decision->verdict == Verdict::ok);
  CHECK(reply->reasoning == R"({"verdict":"giveup","diagnosis":"hopeless"})");

  // vLLM with a reasoning parser: content null, the answer in reasoning_content.
  auto fallback =
      parse_chat_response(200, chat_body("null", "stop", 1, 1, R"(,"reasoning_content":"RISK: 2\nWHY: ok")"));
  REQUIRE(fallback);
  CHECK(fallback->answer_from_reasoning);
  CHECK(parse_screening(fallback->content)->risk == 2);
  auto plain = parse_chat_response(200, chat_body("RISK: 1", "stop", 1, 1, R"(,"reasoning_content":"hm")"));
  REQUIRE(plain);
  CHECK_FALSE(plain->answer_from_reasoning);
  CHECK(plain->content == "RISK: 1");
}

CO_TEST_CASE("a reply cut at max_tokens is asked again once with twice the room, then is a named error",
             "[vlm][serving]") {
  std::atomic<int> calls{0};
  std::atomic<bool> always_cut{false};
  LoopbackServer server([&](const ServerRequest&) {
    ServerReply r;
    const bool cut = always_cut || ++calls % 2 == 1;
    r.body =
        cut ? chat_body(R"({"verdict":"interv)", "length", 500, 120) : chat_body("RISK: 1\nWHY: ok", "stop", 500, 30);
    return r;
  });
  HttpClient http(co.context.get_executor());
  ChatClient<RealClock> chat(http, co.clock, ChatEndpoint{server.url(), "m", "", ThinkingOff::chat_template_kwargs});
  ChatRequest request;
  request.max_tokens = 120;
  auto ok = co_await chat.complete(request);
  REQUIRE(ok);
  CHECK(ok->content == "RISK: 1\nWHY: ok");
  auto sent = server.received();
  REQUIRE(sent.size() == 2);
  CHECK_THAT(sent[0].body, Catch::Contains(R"("max_tokens":120)"));
  CHECK_THAT(sent[1].body, Catch::Contains(R"("max_tokens":240)"));
  CHECK(chat.counters().truncated_replies == 1);
  CHECK(chat.counters().usage.output_tokens == 150);  // the cut reply's tokens count too

  always_cut = true;
  auto cut = co_await chat.complete(request);
  REQUIRE_FALSE(cut);
  CHECK(cut.error().code == errc::invalid_reply);
  CHECK_THAT(cut.error().message, Catch::Contains("cut off at max_tokens (finish_reason \"length\"): at 120"));
  CHECK(chat.counters().truncated_replies == 3);
  CHECK(chat.counters().calls == 2);
  CHECK(chat.counters().attempts == 4);
}

TEST_CASE("with vLLM's limit of 4 images, 16 judge calls of one episode never send a fifth image", "[vlm][serving]") {
  // Reviews and decisions in turn: a long repair-heavy conversation, every turn with a fresh image.
  ImageLimitedServer vllm([](int call) {
    return call % 4 == 1 ? intervene
           : call % 4 == 0
               ? std::string(R"({"verdict":"ok","diagnosis":"fine","expectation_held":"held"})")
               : std::string(R"({"decision":"continue","note":"go on","plan":[{"op":"lift","height_m":0.02}]})");
  });
  JudgeOptions options;
  options.context.judge_turns_kept = 50;  // the image limit, not the turn limit, must do the work
  options.rules.cameras.push_back(CameraInfo{"left", 128, 128});
  asio::io_context context;
  RealClock clock(context);
  HttpClient http(context.get_executor());
  ChatClient<RealClock> chat(http, clock, ChatEndpoint{vllm.server.url(), "m", "", ThinkingOff::chat_template_kwargs});
  ChatConversation<RealClock> conversation(chat, judge_briefing(options), options);
  asio::thread_pool pool(1);
  VlmJudge<RealClock, ChatConversation<RealClock>> judge(conversation, clock, pool, options);
  int calls = 0;
  for (int round = 0; round < 4; ++round) {
    auto decision = run_to_completion(clock, judge.decide(window_input(10 + round)));
    REQUIRE(decision);
    REQUIRE(*decision);
    ++calls;
    for (int segment = 0; segment < 2; ++segment) {
      auto review = run_to_completion(clock, judge.review(review_input(segment)));
      REQUIRE(review);
      REQUIRE(*review);
      ++calls;
    }
    auto verification = window_input(20 + round);
    verification.mode = JudgeMode::verification;
    auto checked = run_to_completion(clock, judge.decide(verification));
    REQUIRE(checked);
    REQUIRE(*checked);
    ++calls;
  }
  CHECK(calls == 16);
  CHECK(vllm.refused == 0);
  CHECK(vllm.most_images == 4);
  CHECK(conversation.images_dropped() == 12);  // 16 images sent in all, the newest 4 kept each time
  // Each prompt ends with this turn's image, and the newest window's image is still in a review's prompt.
  const auto sent = vllm.server.received();
  REQUIRE(sent.size() == 16);
  for (const auto& r : sent) CHECK(count_of(r.body, R"("type":"image_url")") <= 4);
  CHECK_THAT(sent.back().body, Catch::Contains("[image omitted: the server's image limit per prompt]"));
  CHECK_THAT(sent.back().body, Catch::Contains("SEGMENT 2 DONE"));  // the text of old turns is kept
}

CO_TEST_CASE("a failed turn is rolled back, not left in the history", "[vlm][serving]") {
  std::atomic<bool> down{false};
  LoopbackServer server([&](const ServerRequest&) {
    ServerReply r;
    if (down) {
      r.status = 500;
      r.body = R"({"error":{"message":"engine died"}})";
    } else {
      r.body = chat_body(R"({"verdict":"ok","diagnosis":"fine"})");
    }
    return r;
  });
  JudgeOptions options;
  options.rules.cameras.push_back(CameraInfo{"left", 128, 128});
  HttpClient http(co.context.get_executor());
  RetryOptions no_retries;
  no_retries.max_retries = 0;
  ChatClient<RealClock> chat(http, co.clock, ChatEndpoint{server.url(), "m", "", ThinkingOff::chat_template_kwargs},
                             no_retries);
  ChatConversation<RealClock> conversation(chat, judge_briefing(options), options);
  asio::thread_pool pool(1);
  VlmJudge<RealClock, ChatConversation<RealClock>> judge(conversation, co.clock, pool, options);
  // (No co_await inside Catch's macros: they may evaluate their expression more than once.)
  auto first = co_await judge.decide(window_input(1));
  REQUIRE(first);
  const std::size_t before = conversation.messages().size();
  CHECK(before == 3);  // system, user, assistant
  down = true;
  for (int i = 0; i < 3; ++i) {
    auto failed = co_await judge.decide(window_input(2 + i));
    CHECK_FALSE(failed);
  }
  CHECK(conversation.messages().size() == before);
  down = false;
  auto again = co_await judge.decide(window_input(5));
  REQUIRE(again);
  CHECK(conversation.messages().size() == before + 2);
  CHECK(conversation.messages()[before].role == "user");  // user and assistant alternate
  CHECK(conversation.messages()[before + 1].role == "assistant");
}

TEST_CASE("a Responses conversation lost the vLLM way (404 not found) restarts, store is explicit, stateless mode",
          "[vlm][serving]") {
  std::mutex mutex;
  std::set<std::string> stored;
  int next_id = 0;
  LoopbackServer server([&](const ServerRequest& r) {
    std::lock_guard lock(mutex);
    ServerReply reply;
    const auto at = r.body.find(R"("previous_response_id":")");
    if (at != std::string::npos) {
      const auto start = at + 24;  // after "previous_response_id":"
      const std::string id = r.body.substr(start, r.body.find('"', start) - start);
      if (!stored.count(id)) {
        reply.status = 404;  // vLLM's answer (and message) for an id it does not have
        reply.body = R"({"object":"error","message":"Response with id ')" + id +
                     R"(' not found.","type":"NotFoundError","param":null,"code":404})";
        return reply;
      }
    }
    const std::string id = "resp_" + std::to_string(++next_id);
    if (r.body.find(R"("store":true)") != std::string::npos) stored.insert(id);
    reply.body = fmt::format(
        R"({{"id":"{}","status":"completed","output":[{{"type":"message","content":[{{"type":"output_text","text":"turn {}"}}]}}],"usage":{{"input_tokens":10,"output_tokens":2}}}})",
        id, next_id);
    return reply;
  });
  CHECK(conversation_lost(404, R"({"object":"error","message":"Response with id 'resp_9' not found.","code":404})"));
  CHECK_FALSE(conversation_lost(404, R"({"error":{"message":"The model 'gpt-9' does not exist"}})"));
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  auto turn = [&](ResponsesConversation<spotter::testing::ManualClockDouble>& conversation, const std::string& text) {
    std::vector<ContentPart> input;
    input.push_back(ContentPart::of_text(text));
    auto reply = run_to_completion(clock, conversation.turn(input, "", "- decision: ok (fine)\n"));
    REQUIRE(reply);
    REQUIRE(*reply);
    return (*reply)->text;
  };
  ResponsesConversation<spotter::testing::ManualClockDouble> stored_conversation(
      http, clock, ResponsesEndpoint{server.url(), "gpt-5", "", "medium"}, "BRIEFING");
  turn(stored_conversation, "first");
  turn(stored_conversation, "second");
  CHECK(stored_conversation.restarts() == 0);
  {
    std::lock_guard lock(mutex);
    stored.clear();  // the server restarted and lost its store
  }
  turn(stored_conversation, "third");
  CHECK(stored_conversation.restarts() == 1);
  auto sent = server.received();
  REQUIRE(sent.size() == 4);
  CHECK_THAT(sent[0].body, Catch::Contains(R"("store":true)"));
  CHECK(sent[3].body.find("previous_response_id") == std::string::npos);
  CHECK_THAT(sent[3].body, Catch::Contains("- decision: ok (fine)"));  // the recap
  turn(stored_conversation, "fourth");
  CHECK(stored_conversation.restarts() == 1);  // chaining works again: not resent stale

  ResponsesEndpoint stateless{server.url(), "gpt-5", "", "medium"};
  stateless.stateless = true;
  ResponsesConversation<spotter::testing::ManualClockDouble> whole(http, clock, stateless, "BRIEFING");
  turn(whole, "one");
  turn(whole, "two");
  sent = server.received();
  const std::string& last = sent.back().body;
  CHECK_THAT(last, Catch::Contains(R"("store":false)"));
  CHECK(last.find("previous_response_id") == std::string::npos);
  CHECK_THAT(
      last,
      Catch::Contains(
          R"({"role":"user","content":[{"type":"input_text","text":"one"}]},{"role":"assistant","content":[{"type":"output_text","text":"turn )"));
  CHECK_THAT(last, Catch::Contains(R"({"role":"user","content":[{"type":"input_text","text":"two"}]}])"));
}

TEST_CASE("a stored Responses conversation restarts before the server would hold more images than it takes",
          "[vlm][serving]") {
  std::atomic<int> n{0};
  LoopbackServer server([&](const ServerRequest&) {
    ServerReply reply;
    reply.body = fmt::format(
        R"({{"id":"resp_{}","status":"completed","output":[{{"type":"message","content":[{{"type":"output_text","text":"ok"}}]}}]}})",
        ++n);
    return reply;
  });
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  ResponsesEndpoint endpoint{server.url(), "m", "", ""};
  endpoint.max_images = 2;
  ResponsesConversation<spotter::testing::ManualClockDouble> conversation(http, clock, endpoint, "B");
  for (int i = 0; i < 5; ++i) {
    std::vector<ContentPart> input;
    input.push_back(ContentPart::of_image("data:image/png;base64,AA=="));
    REQUIRE(run_to_completion(clock, conversation.turn(input, "", "recap")).value());
  }
  CHECK(conversation.restarts() == 2);  // images 1-2, 3-4, 5: three chains
  const auto sent = server.received();
  CHECK(sent[2].body.find("previous_response_id") == std::string::npos);
  CHECK_THAT(sent[3].body, Catch::Contains(R"("previous_response_id":"resp_3")"));
  CHECK(sent[4].body.find("previous_response_id") == std::string::npos);
}

TEST_CASE("URLs: credentials and query strings redacted on every path, a query in a base URL is refused",
          "[vlm][serving]") {
  struct Case {
    const char* url;
    const char* shown;
  };
  for (const auto& [url, shown] : std::initializer_list<Case>{
           {"http://127.0.0.1:8000", "http://127.0.0.1:8000"},
           {"http://user:pass@host:8000/v1", "http://***@host:8000/v1"},
           {"https://host/?tok=abc", "https://host/?***"},
           {"http://u:p@host/path?tok=abc#frag", "http://***@host/path?***"},
           {"http://host/a@b", "http://host/a@b"},  // an @ in the path is not a credential
           {"http://[::1]:8000/x", "http://[::1]:8000/x"},
       }) {
    INFO(url);
    CHECK(redact_url(url) == shown);
  }
  CHECK(url_host("http://u:p@[::1]:80/") == "::1");
  CHECK(url_host("https://api.openai.com/v1") == "api.openai.com");

  auto query = check_base_url("http://user:pass@host:8000/?tok=secret");
  REQUIRE_FALSE(query);
  CHECK_THAT(query.error().message, Catch::Contains("has a query string"));
  CHECK_THAT(query.error().message, !Catch::Contains("pass") && !Catch::Contains("secret"));
  CHECK_FALSE(check_base_url("http://host/#x"));
  CHECK_FALSE(check_base_url("ftp://host"));
  CHECK(check_base_url("http://host:8000/ ").value() == "http://host:8000");

  // The replica pool: the list is checked the same way, errors and counters never show the secret.
  auto bad = ReplicaPool::parse("http://a:1,http://user:pass@b:2/?tok=secret");
  REQUIRE_FALSE(bad);
  CHECK_THAT(bad.error().message, !Catch::Contains("pass") && !Catch::Contains("secret"));
  auto pool = ReplicaPool::parse("http://user:pass@127.0.0.1:1");
  REQUIRE(pool);
  CHECK(pool->base_url(0) == "http://user:pass@127.0.0.1:1");  // what requests go to
  CHECK(pool->stats(duration{}).at(0).base_url == "http://***@127.0.0.1:1");

  // The transport's and the client's errors: a refused connection to a URL with credentials.
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  RetryOptions no_retries;
  no_retries.max_retries = 0;
  ChatClient<spotter::testing::ManualClockDouble> chat(
      http, clock, ChatEndpoint{"", "m", "sk-key", ThinkingOff::chat_template_kwargs}, no_retries, 1, &*pool);
  std::string traced;
  chat.observe_attempts([&](const AttemptRecord& a) { traced += a.url + " " + a.error; });
  auto refused = run_to_completion(clock, chat.complete(ChatRequest{}));
  REQUIRE(refused);
  REQUIRE_FALSE(*refused);
  const std::string message = refused->error().message + " " + traced;
  CHECK_THAT(message, Catch::Contains("http://***@127.0.0.1:1"));
  CHECK_THAT(message, !Catch::Contains("pass") && !Catch::Contains("sk-key"));

  CHECK(plain_http_key_warning("http://gpu-7:8000", true).has_value());
  CHECK_FALSE(plain_http_key_warning("http://127.0.0.1:8000", true));
  CHECK_FALSE(plain_http_key_warning("https://gpu-7", true));
  CHECK_FALSE(plain_http_key_warning("http://gpu-7:8000", false));
}

TEST_CASE(
    "every attempt is counted and observed, tokens match the server's own counts, a 4xx or an unreadable 200 "
    "is a failure in the replica's health",
    "[vlm][serving]") {
  std::mutex mutex;
  int served = 0;
  std::int64_t server_prompt_tokens = 0;
  LoopbackServer server([&](const ServerRequest&) {
    std::lock_guard lock(mutex);
    ServerReply r;
    switch (served++ % 5) {
      case 0:
        r.status = 429;
        r.headers.emplace_back("retry-after-ms", "1500");
        r.body = R"({"error":{"message":"busy"}})";
        return r;
      case 1:
        r.status = 500;
        r.body = R"({"error":{"message":"engine died"}})";
        return r;
      case 2:
        server_prompt_tokens += 300;
        r.body = chat_body("RISK: 1\nWHY: fine", "stop", 300, 7);
        return r;
      case 3:
        server_prompt_tokens += 200;
        r.body = R"({"choices":[],"usage":{"prompt_tokens":200,"completion_tokens":0}})";  // nothing to read
        return r;
      default:
        r.status = 400;
        r.body = R"({"error":{"message":"bad request"}})";
        return r;
    }
  });
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  auto pool = ReplicaPool::parse(server.url());
  REQUIRE(pool);
  ChatClient<spotter::testing::ManualClockDouble> chat(
      http, clock, ChatEndpoint{"", "m", "", ThinkingOff::chat_template_kwargs}, RetryOptions{}, 1, &*pool);
  std::vector<AttemptRecord> seen;
  chat.observe_attempts([&](const AttemptRecord& a) { seen.push_back(a); });
  auto first = run_to_completion(clock, chat.complete(ChatRequest{}));  // 429, 500, then the answer
  REQUIRE(first);
  REQUIRE(*first);
  REQUIRE(seen.size() == 3);
  CHECK(seen[0].status == 429);
  CHECK(seen[0].retry_in == std::chrono::milliseconds(1500));
  CHECK(seen[0].error == "HTTP 429: busy");
  CHECK(seen[1].error == "HTTP 500: engine died");
  CHECK(seen[2].error.empty());
  auto second = run_to_completion(clock, chat.complete(ChatRequest{}));  // an unreadable 200 (not retried)
  REQUIRE(second);
  CHECK_FALSE(*second);
  auto third = run_to_completion(clock, chat.complete(ChatRequest{}));  // a 400
  REQUIRE(third);
  CHECK_FALSE(*third);
  REQUIRE(seen.size() == 5);
  CHECK(seen[3].error == "the response has no choices");
  const auto& c = chat.counters();
  CHECK(c.calls == 3);
  CHECK(c.attempts == served);
  CHECK(c.failed_attempts == 4);
  CHECK(c.usage.input_tokens == server_prompt_tokens);  // the unreadable reply's tokens count too
  const auto stats = pool->stats(clock.now());
  CHECK(stats.at(0).requests == served);
  CHECK(stats.at(0).failures == 4);
  CHECK(stats.at(0).client_errors == 1);  // the 400
  CHECK_FALSE(stats.at(0).healthy);       // down since the unreadable 200 (a 400 does not mark it down)
}

TEST_CASE("a client error counts against a replica but does not send its sessions elsewhere", "[vlm][serving]") {
  std::atomic<int> first{0}, second{0};
  LoopbackServer a([&](const ServerRequest&) {
    ++first;
    ServerReply r;
    r.status = 400;
    r.body = R"({"object":"error","message":"This model's maximum context length is 32768 tokens.","code":400})";
    return r;
  });
  LoopbackServer b([&](const ServerRequest&) {
    ++second;
    ServerReply r;
    r.body = chat_body("RISK: 1\nWHY: fine", "stop", 10, 2);
    return r;
  });
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  HttpClient http(io.get_executor());
  auto pool = ReplicaPool::parse(a.url() + "," + b.url());
  REQUIRE(pool);
  ChatClient<spotter::testing::ManualClockDouble> chat(
      http, clock, ChatEndpoint{"", "m", "", ThinkingOff::chat_template_kwargs}, RetryOptions{}, 1, &*pool);
  // A session whose home is the replica that refuses the prompt.
  std::string session;
  for (int i = 0; session.empty(); ++i)
    if (pool->route("episode-" + std::to_string(i), clock.now()).front() == 0) session = "episode-" + std::to_string(i);
  for (int call = 0; call < 3; ++call) {
    auto reply = run_to_completion(clock, chat.complete(ChatRequest{}, session));
    REQUIRE(reply);
    REQUIRE_FALSE(*reply);  // the request's fault: no failover, the error is the caller's
    CHECK_THAT(reply->error().message, Catch::Contains("maximum context length"));
  }
  CHECK(first.load() == 3);  // every call went home: a 400 did not mark the replica down
  CHECK(second.load() == 0);
  const auto stats = pool->stats(clock.now());
  CHECK(stats.at(0).failures == 3);
  CHECK(stats.at(0).client_errors == 3);
  CHECK(stats.at(0).healthy);
}

TEST_CASE("a call's deadline bounds its retries: a server that always asks to retry later is given up in time",
          "[vlm][serving]") {
  LoopbackServer server([](const ServerRequest&) {
    ServerReply r;
    r.status = 503;
    r.headers.emplace_back("retry-after", "10");
    r.body = R"({"error":{"message":"overloaded"}})";
    return r;
  });
  asio::io_context io;
  spotter::testing::ManualClockDouble clock{io};
  clock.sleeps_advance = true;
  HttpClient http(io.get_executor());
  RetryOptions many;
  many.max_retries = 10;
  ChatClient<spotter::testing::ManualClockDouble> chat(
      http, clock, ChatEndpoint{server.url(), "m", "", ThinkingOff::chat_template_kwargs}, many);
  auto r = run_to_completion(clock, chat.complete(ChatRequest{}, {}, std::chrono::seconds(25)));
  REQUIRE(r);
  REQUIRE_FALSE(*r);
  CHECK_THAT(r->error().message, Catch::Contains("HTTP 503: overloaded"));
  CHECK(server.requests() == 3);  // at 0, 10 and 20 s; the next would start after the deadline
  CHECK(clock.now() == std::chrono::seconds(20));
}

CO_TEST_CASE("a server that stops sending is named as stalled", "[vlm][serving]") {
  auto gate = std::make_shared<spotter::testing::Gate>();
  LoopbackServer server([gate](const ServerRequest&) {
    ServerReply r;
    r.hold = gate;  // released when the test is over
    r.body = "{}";
    return r;
  });
  HttpOptions options;
  options.stall_after = std::chrono::seconds(1);
  HttpClient http(co.context.get_executor(), options);
  HttpRequest request;
  request.url = server.url("/v1/chat/completions");
  request.timeout = std::chrono::seconds(60);
  auto r = co_await http.send(request);
  gate->release();
  REQUIRE_FALSE(r);
  CHECK(r.error().code == errc::timeout);
  CHECK_THAT(r.error().message, Catch::Contains("stalled: no byte arrived for 1 s"));
  CHECK_THAT(r.error().message, Catch::Contains(server.url()));
}

CO_TEST_CASE("the stall rule is time since the last byte: a trickling reply lives, silence ends within stall + 1 s",
             "[vlm][serving]") {
  LoopbackServer trickle([](const ServerRequest&) {
    ServerReply r;
    r.body = "{\"a\":1}";  // 7 bytes, one per 500 ms: 3.5 s in all, more than three times the stall limit
    r.byte_interval = std::chrono::milliseconds(500);
    return r;
  });
  HttpOptions options;
  options.stall_after = std::chrono::seconds(1);
  HttpClient http(co.context.get_executor(), options);
  HttpRequest request;
  request.url = trickle.url("/v1/chat/completions");
  request.timeout = std::chrono::seconds(30);
  auto alive = co_await http.send(request);
  REQUIRE(alive);
  CHECK(alive->body == "{\"a\":1}");

  auto gate = std::make_shared<spotter::testing::Gate>();
  LoopbackServer silent([gate](const ServerRequest&) {
    ServerReply r;
    r.hold = gate;
    return r;
  });
  request.url = silent.url("/v1/chat/completions");
  const auto sent = std::chrono::steady_clock::now();
  auto r = co_await http.send(request);
  const auto detected = std::chrono::steady_clock::now() - sent;
  gate->release();
  REQUIRE_FALSE(r);
  CHECK_THAT(r.error().message, Catch::Contains("stalled: no byte arrived for 1 s"));
  CHECK(detected >= std::chrono::seconds(1));
  CHECK(detected < std::chrono::seconds(2));  // the documented rule; curl's average took 11.2 s for a 5 s limit
}

TEST_CASE("tile labels are drawn in the label strips and nowhere else", "[vlm][serving]") {
  auto chunk = std::make_shared<ChunkRecord>();
  Frame frame;
  frame.step = 48;
  auto pixels = std::make_shared<std::uint8_t[]>(64 * 64 * 3);  // black camera images
  frame.images.push_back(NamedImage{"left", Image{64, 64, pixels}});
  chunk->frames.push_back(frame);
  std::vector<ChunkPtr> chunks{chunk};
  MontageLayout layout;
  layout.cameras = {"left"};
  layout.tile_width = layout.tile_height = 128;
  layout.label_px = 24;
  Montage m = build_montage(chunks, layout);
  const Image before = m.image;
  draw_labels(m);
  int in_strip = 0, elsewhere = 0;
  for (int y = 0; y < m.image.height; ++y)
    for (int x = 0; x < m.image.width; ++x)
      if (m.image.rgb[static_cast<std::size_t>((y * m.image.width + x) * 3)] == 255) ++(y < 24 ? in_strip : elsewhere);
  CHECK(in_strip > 50);  // "left step 48" at twice the font's size
  CHECK(elsewhere == 0);
  CHECK(before.rgb[0] == 24);  // the montage built before is untouched (images are immutable)
}
