// The VLM judge against a scripted chat server on 127.0.0.1: decisions, verification, reviews, an invalid reply
// sent back once with the validator's message, context compaction and the visible restart with a recap.
#include "spotter/backends/vlm/vlm_judge.hpp"

#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/io_context.hpp>
#include <atomic>
#include <catch2/catch.hpp>
#include <deque>
#include <mutex>

#include "co_test.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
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
// A chat server that answers with the scripted contents in order (and a prompt-token count).
struct ScriptedChatServer {
  explicit ScriptedChatServer(std::vector<std::string> replies, std::int64_t prompt_tokens = 1000)
      : contents(replies.begin(), replies.end()), server([this, prompt_tokens](const ServerRequest&) {
          std::lock_guard lock(mutex);
          ServerReply r;
          const std::string content = contents.empty() ? std::string("{}") : contents.front();
          if (!contents.empty()) contents.pop_front();
          r.body = R"({"choices":[{"message":{"content":)" + json_string(content) +
                   fmt::format(R"(}}}}],"usage":{{"prompt_tokens":{},"completion_tokens":50}}}})", prompt_tokens);
          return r;
        }) {}
  std::mutex mutex;
  std::deque<std::string> contents;
  LoopbackServer server;
};

struct JudgeRig {
  explicit JudgeRig(const std::string& url, JudgeOptions o = {})
      : options(with_camera(std::move(o))),
        clock(context),
        http(context.get_executor()),
        chat(http, clock, ChatEndpoint{url, "judge-model", "", ThinkingOff::chat_template_kwargs}),
        conversation(chat, judge_briefing(options), options),
        pool(1),
        judge(conversation, clock, pool, options) {}
  static JudgeOptions with_camera(JudgeOptions o) {
    o.rules.cameras.push_back(CameraInfo{"left", 128, 128});
    return o;
  }
  template <class T>
  T run(task<result<T>> work) {
    auto value = test::co_run(clock, std::move(work));
    REQUIRE(value);
    return std::move(*value);
  }
  JudgeOptions options;
  asio::io_context context;
  RealClock clock;
  HttpClient http;
  ChatClient<RealClock> chat;
  ChatConversation<RealClock> conversation;
  asio::thread_pool pool;
  VlmJudge<RealClock, ChatConversation<RealClock>> judge;
};

JudgeInput decision_input() {
  JudgeInput in;
  in.trigger = "two consecutive flagged checks";
  in.episode.instruction = "pick up the lime";
  in.episode.chunk_steps = 16;
  auto chunk = std::make_shared<ChunkRecord>();
  chunk->index = 3;
  chunk->arms.push_back(ArmTelemetry{});
  Frame frame;
  auto pixels = std::make_shared<std::uint8_t[]>(16 * 16 * 3);
  frame.images.push_back(NamedImage{"left", Image{16, 16, pixels}});
  chunk->frames.push_back(frame);
  in.window.chunks.push_back(chunk);
  return in;
}

const std::string intervene =
    R"({"verdict":"intervene","diagnosis":"missed grasp","expectation":"aperture above 20 mm after the lift","plan":[{"op":"set_gripper","command":"open"},{"op":"lift","height_m":0.05}]})";
}  // namespace

TEST_CASE("a decision: briefing, montage and telemetry go out, the plan comes back validated", "[vlm][judge]") {
  ScriptedChatServer chat({intervene});
  JudgeRig rig(chat.server.url());
  const Decision d = rig.run(rig.judge.decide(decision_input()));
  CHECK(d.verdict == Verdict::intervene);
  CHECK(d.plan.steps.size() == 2);
  CHECK(d.usage.input_tokens == 1000);
  const std::string sent = chat.server.received().at(0).body;
  CHECK_THAT(sent, Catch::Contains("move_to"));              // the primitive interface is in the briefing
  CHECK_THAT(sent, Catch::Contains("\"response_format\""));  // structured output
  CHECK_THAT(sent, Catch::Contains("\"temperature\":0.2,\"max_tokens\":3000"));
  CHECK_THAT(sent, Catch::Contains("data:image/jpeg;base64,"));  // the montage
  CHECK_THAT(sent, Catch::Contains("chunk length in use: 16 steps"));
}

TEST_CASE("an invalid reply goes back once with the validator's message, twice invalid is an error", "[vlm][judge]") {
  ScriptedChatServer chat({R"({"verdict":"intervene","diagnosis":"x"})", intervene});
  JudgeRig rig(chat.server.url());
  const Decision d = rig.run(rig.judge.decide(decision_input()));
  CHECK(d.verdict == Verdict::intervene);
  REQUIRE(chat.server.requests() == 2);
  CHECK_THAT(chat.server.received().at(1).body, Catch::Contains("Your reply was invalid:"));
  CHECK_THAT(chat.server.received().at(1).body, Catch::Contains("needs an \\\"expectation\\\""));

  ScriptedChatServer bad({"I think it is fine.", R"({"verdict":"maybe"})"});
  JudgeRig rig2(bad.server.url());
  auto outcome = run_to_completion(rig2.clock, rig2.judge.decide(decision_input()));
  REQUIRE(outcome);
  REQUIRE_FALSE(*outcome);
  CHECK(outcome->error().code == errc::invalid_reply);
  CHECK_THAT(outcome->error().message, Catch::Contains("invalid twice"));
}

TEST_CASE("verification and review replies", "[vlm][judge]") {
  ScriptedChatServer chat(
      {R"({"verdict":"ok","diagnosis":"the lime is held","expectation_held":"held"})",
       R"({"decision":"continue","note":"lower","plan":[{"op":"move_by","offset_m":[0,0,-0.03]}]})"});
  JudgeRig rig(chat.server.url());
  JudgeInput in = decision_input();
  in.mode = JudgeMode::verification;
  in.expectation = "aperture above 20 mm";
  const Decision v = rig.run(rig.judge.decide(in));
  REQUIRE(v.expectation_check);
  CHECK(*v.expectation_check == ExpectationOutcome::held);
  CHECK_THAT(chat.server.received().at(0).body, Catch::Contains("Previous expectation: aperture above 20 mm"));
  SegmentReport report;
  report.stop = StopReason::plan_complete;
  report.log.push_back("1 lift arm 0: moved 0.050 m");
  ReviewInput review;
  review.report = &report;
  review.segments_left = 2;
  review.primitives_left = 6;
  review.checkpoint.images.push_back(NamedImage{"left", in.window.chunks[0]->frames[0].images[0].image});
  const Review r = rig.run(rig.judge.review(review));
  CHECK(r.verdict == ReviewVerdict::continue_repair);
  CHECK(r.next.steps.size() == 1);
  CHECK_THAT(chat.server.received().at(1).body, Catch::Contains("1 lift arm 0: moved 0.050 m"));
}

TEST_CASE("older turns lose their images, past the token threshold the judge restarts with a visible recap",
          "[vlm][judge]") {
  const std::string ok = R"({"verdict":"ok","diagnosis":"fine"})";
  JudgeOptions options;
  options.context.judge_turns_kept = 1;
  options.context.restart_tokens = 150'000;
  ScriptedChatServer chat({ok, ok, ok, ok}, 120'000);
  JudgeRig rig(chat.server.url(), options);
  for (int i = 0; i < 3; ++i) CHECK(rig.run(rig.judge.decide(decision_input())).verdict == Verdict::ok);
  CHECK(rig.judge.restarts() == 0);
  const std::string third = chat.server.received().at(2).body;
  CHECK_THAT(third, Catch::Contains("[image omitted: an older turn]"));

  JudgeOptions tight;
  tight.context.restart_tokens = 100'000;
  ScriptedChatServer big({ok, ok}, 120'000);
  JudgeRig rig2(big.server.url(), tight);
  CHECK(rig2.run(rig2.judge.decide(decision_input())).verdict == Verdict::ok);
  CHECK(rig2.judge.restarts() == 0);
  const Decision restarted = rig2.run(rig2.judge.decide(decision_input()));  // starts with the restart
  CHECK(rig2.judge.restarts() == 1);
  CHECK(restarted.diagnosis == "[conversation restarted with a recap] fine");  // the trace's verdict shows it
  const std::string after = big.server.received().at(1).body;
  CHECK_THAT(after, Catch::Contains("The conversation was restarted"));
  CHECK(after.find("DECISION") != std::string::npos);
  CHECK_THAT(after, Catch::Contains("- decision: ok (fine)"));
}

TEST_CASE("lessons: titles in the briefing, the retrieved ones in each prompt, counted in its tokens", "[vlm][judge]") {
  auto library = std::make_shared<lessons::Library>();
  const auto add = [&](std::string id, lessons::LessonKind kind, std::vector<std::string> keywords,
                       lessons::Scope scope) {
    lessons::Lesson l;
    l.id = id;
    l.kind = kind;
    l.title = "Title of " + id;
    l.applies_when = "When " + id + ".";
    l.keywords = std::move(keywords);
    l.scope = scope;
    l.conclusion = "Conclusion of " + id + ".";
    l.how_to_apply = "Apply " + id + ".";
    library->lessons.push_back(std::move(l));
  };
  add("drawer-pull", lessons::LessonKind::strategy, {"drawer", "a", "b", "c", "d"}, lessons::Scope::mechanism);
  add("lime-rolls", lessons::LessonKind::strategy, {"lime", "rolls", "b", "c", "d"}, lessons::Scope::pick_and_place);
  add("wrist-aim", lessons::LessonKind::primitive, {"move to", "a", "b", "c", "d"}, lessons::Scope::any);
  JudgeOptions options;
  options.lessons = library;
  options.instruction = "pick up the lime";
  ScriptedChatServer chat({intervene, R"({"decision":"fixed","note":"done"})"}, 4321);
  JudgeRig rig(chat.server.url(), options);
  const Decision d = rig.run(rig.judge.decide(decision_input()));
  CHECK(d.usage.input_tokens == 4321);  // the server's count of the prompt, lessons included
  const std::string sent = chat.server.received().at(0).body;
  CHECK_THAT(sent, Catch::Contains("General lessons learned on other episodes"));
  CHECK_THAT(sent, Catch::Contains("- [lime-rolls] Title of lime-rolls"));
  CHECK_THAT(sent, Catch::Contains("- [wrist-aim] Title of wrist-aim"));
  CHECK(sent.find("drawer-pull") == std::string::npos);  // a mechanism lesson, on a pick-and-place task
  CHECK_THAT(sent, Catch::Contains("Lessons for this call:"));
  CHECK_THAT(sent, Catch::Contains("How to apply: Apply lime-rolls."));
  CHECK(sent.find("Apply wrist-aim.") == std::string::npos);  // unmatched, and only a repair brings it unmatched
  SegmentReport report;
  report.stop = StopReason::plan_complete;
  report.log.push_back("1 lift arm 0: moved 0.050 m");
  ReviewInput review;
  review.report = &report;
  review.episode.instruction = "pick up the lime";
  review.checkpoint.images.push_back(NamedImage{"left", decision_input().window.chunks[0]->frames[0].images[0].image});
  rig.run(rig.judge.review(review));
  const std::string reviewed = chat.server.received().at(1).body;
  CHECK_THAT(reviewed, Catch::Contains("Apply wrist-aim."));

  JudgeOptions none;
  ScriptedChatServer plain({intervene});
  JudgeRig bare(plain.server.url(), none);
  bare.run(bare.judge.decide(decision_input()));
  CHECK(plain.server.received().at(0).body.find("Lessons") == std::string::npos);
}

TEST_CASE("1-shot: the example episode opens the first window's turn, its images within the per-prompt limit",
          "[vlm][judge]") {
  auto exemplar = std::make_shared<lessons::Exemplar>();
  exemplar->id = "pickcubetoplate-195-10-spotter";
  exemplar->episode = "PickCubeToPlate:195:10";
  exemplar->narrative = "Task: pick up the red cube. The judge regrasped it.";
  exemplar->telemetry = "  3.20 s  verdict  chunks 1-4  intervene: missed grasp\n";
  for (int i = 1; i <= 3; ++i)
    exemplar->images.push_back({fmt::format("0{}.jpg", i), fmt::format("caption {}", i), {0xff, 0xd8, 0xff}});
  JudgeOptions options;
  options.exemplar = exemplar;
  options.exemplar_images = 2;  // a server that takes 3 per prompt, less the window's montage
  const std::string ok = R"({"verdict":"ok","diagnosis":"fine"})";
  ScriptedChatServer chat({ok, ok}, 2500);
  JudgeRig rig(chat.server.url(), options);
  const Decision first = rig.run(rig.judge.decide(decision_input()));
  CHECK(first.usage.input_tokens == 2500);  // the server's count, the example included
  rig.run(rig.judge.decide(decision_input()));
  const std::string sent = chat.server.received().at(0).body;
  const auto count = [](const std::string& body, std::string_view what) {
    int n = 0;
    for (auto at = body.find(what); at != std::string::npos; at = body.find(what, at + 1)) ++n;
    return n;
  };
  CHECK_THAT(sent, Catch::Contains("AN EXAMPLE EPISODE from the learning runs (PickCubeToPlate:195:10, repair)"));
  CHECK_THAT(sent, Catch::Contains("intervene: missed grasp"));  // its telemetry
  CHECK(count(sent, "data:image/jpeg;base64,") == 3);            // two of the example's and the window's montage
  CHECK_THAT(sent, Catch::Contains("Example image: caption 2"));
  CHECK(sent.find("caption 3") == std::string::npos);  // the last ones are dropped first
  CHECK(sent.find("END OF THE EXAMPLE") < sent.find("DECISION."));
  // Once per conversation: the second call carries the first turn (kept in full) but sends no second copy.
  const std::string second = chat.server.received().at(1).body;
  CHECK(count(second, "AN EXAMPLE EPISODE") == 1);
}

TEST_CASE("the same judge over the Responses API continues the conversation server-side", "[vlm][judge]") {
  auto served = std::make_shared<std::atomic<int>>(0);
  LoopbackServer server([served](const ServerRequest&) {
    ServerReply r;
    const int n = ++*served;
    const std::string text = n == 1 ? R"({"verdict":"intervene"})" : intervene;  // invalid first, then valid
    r.body = fmt::format(
        R"({{"id":"resp_{}","status":"completed","output":[{{"type":"message","content":[{{"type":"output_text","text":{}}}]}}],"usage":{{"input_tokens":700,"input_tokens_details":{{"cached_tokens":600}},"output_tokens":60,"output_tokens_details":{{"reasoning_tokens":20}}}}}})",
        n, json_string(text));
    return r;
  });
  JudgeOptions options;
  options.rules.cameras.push_back(CameraInfo{"left", 128, 128});
  asio::io_context context;
  RealClock clock(context);
  HttpClient http(context.get_executor());
  ResponsesConversation<RealClock> conversation(http, clock, ResponsesEndpoint{server.url(), "gpt-5", "", "medium"},
                                                judge_briefing(options));
  asio::thread_pool pool(1);
  VlmJudge<RealClock, ResponsesConversation<RealClock>> judge(conversation, clock, pool, options);
  auto d = run_to_completion(clock, judge.decide(decision_input()));
  REQUIRE(d);
  REQUIRE(*d);
  CHECK((*d)->verdict == Verdict::intervene);
  CHECK((*d)->usage == Usage{1400, 120, 1200, 40});  // both attempts counted
  const auto sent = server.received();
  REQUIRE(sent.size() == 2);
  CHECK_THAT(sent[0].body, Catch::Contains(R"("type":"input_image")"));
  CHECK_THAT(sent[1].body, Catch::Contains(R"("previous_response_id":"resp_1")"));
  CHECK_THAT(sent[1].body, Catch::Contains("Your reply was invalid:"));
}

TEST_CASE(
    "in an episode, a judge whose server fails or answers nonsense is retried, then recorded, the episode "
    "goes on",
    "[vlm][judge]") {
  // Every judge call fails: 500, then a reply that is not JSON twice, then a reset, in turn.
  auto calls = std::make_shared<std::atomic<int>>(0);
  LoopbackServer server([calls](const ServerRequest&) {
    ServerReply r;
    const int n = (*calls)++ % 4;
    if (n == 0) {
      r.status = 500;
      r.body = R"({"error":{"message":"engine died"}})";
    } else if (n == 3) {
      r.reset = true;
      r.body = "{}";
    } else {
      r.body = R"({"choices":[{"message":{"content":"I cannot decide."}}]})";
    }
    return r;
  });
  asio::io_context context;
  RealClock clock(context);
  HttpClient http(context.get_executor());
  RetryOptions no_retries;
  no_retries.max_retries = 0;
  ChatClient<RealClock> chat(http, clock, ChatEndpoint{server.url(), "judge", "", ThinkingOff::chat_template_kwargs},
                             no_retries);
  JudgeOptions options;
  ChatConversation<RealClock> conversation(chat, judge_briefing(options), options);
  asio::thread_pool pool(1);
  VlmJudge<RealClock, ChatConversation<RealClock>> judge(conversation, clock, pool, options);
  spotter::testing::ScriptedEnvironment env(clock, 1e9);
  spotter::testing::ScriptedPolicy policy(clock, 32, 16);
  spotter::testing::ScriptedScreener screener(clock);
  screener.risk = [](const Window&) { return 8; };  // every window flagged
  spotter::testing::ScriptedRepairExecutor repairer(clock, 10, 1e9);
  auto config = make_config({.task_id = "PickLimeToPlate", .instruction = "pick up the lime", .step_budget = 16 * 10});
  config.judge_retry.initial_backoff = duration::zero();  // no wall-clock sleeps in a test
  config.judge_retry.max_backoff = duration::zero();
  Trace trace;
  auto never = [] { return false; };
  auto result = run_to_completion(
      clock, run_episode(clock, Robot{env, policy}, Supervision{screener, judge, repairer}, never, config, trace));
  REQUIRE(result);
  CHECK(result->end_reason == EndReason::budget_spent);
  CHECK(result->interventions == 0);  // a failed judge never moves the robot
  std::string failures;
  for (const auto& e : trace.events())
    if (e.kind == EventKind::judge_failure || e.kind == EventKind::judge_call) failures += e.detail + "\n";
  INFO(failures);
  CHECK_THAT(failures, Catch::Contains("HTTP 500: engine died"));
  CHECK_THAT(failures, Catch::Contains("invalid twice"));
}
