// The evaluation with VLM supervision, against a loopback test double of a chat-completions server: the servers
// are checked before the first episode (a bad one named by URL, never with its key), and episodes run as
// coroutine lanes on one io_context, sharing one HTTP client.
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>

#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/learning.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/lesson.hpp"
#include "temp_dir.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::eval;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {
ServerReply reply(int status, std::string body) {
  ServerReply r;
  r.status = status;
  r.body = std::move(body);
  return r;
}

std::string chat_reply(const std::string& content) {
  std::string body = R"({"choices":[{"index":0,"message":{"role":"assistant","content":)";
  append_json_string(body, content);
  return body +
         R"(}}],"usage":{"prompt_tokens":120,"completion_tokens":9,"prompt_tokens_details":{"cached_tokens":100}}})";
}

int images_in(const std::string& body) {
  int n = 0;
  constexpr std::string_view part = R"("type":"image_url")";
  for (auto at = body.find(part); at != std::string::npos; at = body.find(part, at + part.size())) ++n;
  return n;
}

/// TEST DOUBLE of a vLLM server with a reasoning parser, served with --limit-mm-per-prompt '{"image": 4}': more
/// images are refused with vLLM's 400. Both models think aloud first, in a <think> block that says the opposite of
/// the answer: the screener model flags every window, the judge model finds nothing wrong.
ServerReply vlm_double(const ServerRequest& request, std::atomic<int>& screener_calls, std::atomic<int>& judge_calls,
                       std::atomic<int>* refused = nullptr) {
  if (request.target != "/v1/chat/completions") return reply(404, "{}");
  if (images_in(request.body) > 4) {
    if (refused != nullptr) ++*refused;
    return reply(400, R"({"object":"error","message":"At most 4 image(s) may be provided in one prompt.","code":400})");
  }
  // Every prompt says which montage row is which camera.
  if (images_in(request.body) > 0 &&
      request.body.find("rows top to bottom are the left, right and wrist cameras") == std::string::npos)
    return reply(400, R"({"error":{"message":"a montage without its caption"}})");
  if (request.body.find(R"("model":"screener-double")") != std::string::npos) {
    ++screener_calls;
    return reply(200, chat_reply("<think>RISK: 0 it looks fine</think>\nRISK: 8\nWHY: the grasp may have missed"));
  }
  ++judge_calls;
  return reply(200, chat_reply(R"(<think>{"verdict":"giveup","diagnosis":"hopeless"}</think>)"
                               R"({"verdict":"ok","diagnosis":"the gripper holds the object"})"));
}

EvalConfig vlm_config(const std::string& url, const std::string& out) {
  EvalConfig c;
  c.run.arms = {Arm::spotter};
  c.run.lanes = 2;
  c.run.out = out;
  c.supervisor.kind = eval::SupervisorKind::vlm;
  c.supervisor.vlm.urls = {url};
  c.supervisor.vlm.model = "judge-double";
  c.supervisor.vlm.screener_model = "screener-double";
  c.supervisor.vlm.timeout_s = 30;
  return c;
}
}  // namespace

TEST_CASE("VLM-supervised episodes run as coroutine lanes against the configured server", "[eval][vlm]") {
  std::atomic<int> screener_calls{0}, judge_calls{0}, refused{0};
  LoopbackServer server([&](const ServerRequest& r) { return vlm_double(r, screener_calls, judge_calls, &refused); });
  const auto dir =
      (std::filesystem::temp_directory_path() / ("spotter_vlm_run_" + std::to_string(::getpid()))).string();
  std::filesystem::remove_all(dir);
  EvalConfig c = vlm_config(server.url(), dir);
  c.policy.missed_grasp = 1;  // every grasp misses and the judge never repairs: whole episodes of judge calls
  c.policy.retry_by_chance = 0;
  c.episode.context = ContextPreset::short_context;  // one flag calls the judge
  REQUIRE(preflight(c));
  const auto set = grid_set({"PickLimeToPlate"}, 500, 2);
  const int preflight_requests = server.requests();
  RunOptions options;
  auto report = run_evaluation(c, set, options);
  REQUIRE(report);
  if (report->failure) FAIL(report->failure->message);
  CHECK(report->ran == 2);
  auto file = read_results(report->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 2);
  int windows = 0, calls = 0, attempts = 0, cancelled_attempts = 0;
  std::int64_t input_tokens = 0;
  for (const auto& l : file->lines) {
    windows += l.screened_windows;
    calls += l.judge_calls;
    attempts += l.http_attempts;
    input_tokens += l.tokens.input_tokens;
    CHECK(l.tokens.cached_tokens > 0);
    CHECK(l.interventions == 0);  // the judge found nothing to repair (not the "giveup" inside its thinking)
    CHECK(l.judge_calls >= 10);   // a whole episode of judge calls (the screener's "RISK: 0" thinking is not read)
    CHECK(l.http_failures == 0);
    // The trace streamed while the episode ran was replaced by the whole trace, which has every attempt.
    CHECK_FALSE(std::filesystem::exists(dir + "/" + l.trace + ".partial"));
    std::ifstream trace(dir + "/" + l.trace);
    int traced_attempts = 0;
    for (std::string line; std::getline(trace, line);)
      if (line.find(R"("kind":"http_attempt")") != std::string::npos) {
        ++traced_attempts;
        // No 400 reached the trace; an attempt the episode's end cut short is there, marked cancelled.
        if (line.find(R"("cancelled":true)") == std::string::npos)
          CHECK_THAT(line, Catch::Contains(R"("http_status":200)"));
        else
          ++cancelled_attempts;
      }
    CHECK(traced_attempts == l.http_attempts);
  }
  CHECK(refused.load() == 0);  // the image limit of 4 held for every judge call of both episodes
  // Every screening the server answered (less preflight's) is counted, but for the one an episode's end may cut
  // short after the server saw it (at most one per episode: its calls in flight are cancelled at the end).
  const int answered = screener_calls.load() - 1;
  CHECK(windows <= answered);
  CHECK(answered <= windows + static_cast<int>(file->lines.size()));
  // A judge call the end cut short may not have reached the server (at most one per episode).
  CHECK(calls <= judge_calls.load() + static_cast<int>(file->lines.size()));
  // Every request the server saw is in a line; a cancelled attempt may or may not have reached it, and has no
  // reply whose tokens could be counted.
  const int seen = server.requests() - preflight_requests;
  CHECK(attempts - cancelled_attempts <= seen);
  CHECK(seen <= attempts);
  CHECK(input_tokens == 120 * (attempts - cancelled_attempts));  // the tokens the server reported, every one
  std::filesystem::remove_all(dir);
}

TEST_CASE("a server that refuses or is absent is named with its URL before any episode, never with the key",
          "[eval][vlm]") {
  ::setenv("SPOTTER_TEST_VLM_KEY", "sk-secret-123", 1);
  LoopbackServer refusing([](const ServerRequest& r) {
    CHECK(r.header("authorization") == "Bearer sk-secret-123");
    return reply(401, R"({"error":{"message":"invalid API key"}})");
  });
  EvalConfig c = vlm_config(refusing.url(), "unused");
  c.supervisor.vlm.key_env = "SPOTTER_TEST_VLM_KEY";
  c.supervisor.vlm.urls.push_back("http://user:pw@127.0.0.1:1/?token=abc");  // nothing listens on port 1
  auto checked = preflight(c);
  REQUIRE_FALSE(checked);
  const std::string& m = checked.error().message;
  CHECK_THAT(m, Catch::Contains(refusing.url() + " (model judge-double): HTTP 401: invalid API key"));
  CHECK_THAT(m, Catch::Contains("http://***@127.0.0.1:1/?*** (model judge-double): "));
  CHECK_THAT(m, !Catch::Contains("sk-secret-123"));
  CHECK_THAT(m, !Catch::Contains("pw@"));
  CHECK_THAT(m, !Catch::Contains("token=abc"));

  c.supervisor.vlm.key_env = "SPOTTER_TEST_VLM_KEY_UNSET";
  ::unsetenv("SPOTTER_TEST_VLM_KEY_UNSET");
  auto unset = preflight(c);
  REQUIRE_FALSE(unset);
  CHECK_THAT(unset.error().message,
             Catch::Contains("supervisor.key_env names SPOTTER_TEST_VLM_KEY_UNSET, which is not set"));
  ::unsetenv("SPOTTER_TEST_VLM_KEY");
}

TEST_CASE("an API key over plain http to another machine is refused before any request, unless allowed",
          "[eval][vlm]") {
  ::setenv("SPOTTER_TEST_VLM_KEY", "sk-secret-123", 1);
  std::atomic<int> seen{0};
  LoopbackServer local([&](const ServerRequest&) {
    ++seen;
    return reply(200, R"({"choices":[{"message":{"content":"OK"}}]})");
  });
  EvalConfig c = vlm_config(local.url(), "unused");
  c.supervisor.vlm.key_env = "SPOTTER_TEST_VLM_KEY";
  // 0.0.0.0 is not a loopback name by the rule (so the key counts as leaving), yet Linux connects it to this
  // machine: the allowed case below stays on loopback.
  const std::string elsewhere = "http://0.0.0.0:" + local.url().substr(local.url().rfind(':') + 1);
  c.supervisor.vlm.urls.push_back(elsewhere);
  auto refused = preflight(c);
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("the API key would go over plain http to " + elsewhere));
  CHECK_THAT(refused.error().message, Catch::Contains("supervisor.allow_plain_http_key = true"));
  CHECK(seen == 0);  // not even the loopback server, listed first, got the key
  c.supervisor.vlm.allow_plain_http_key = true;
  std::vector<std::string> warnings;
  CHECK(preflight(c, &warnings));
  CHECK(seen > 0);
  REQUIRE(warnings.size() == 1);
  CHECK_THAT(warnings[0], Catch::Contains("the API key goes over plain http to " + elsewhere));
  ::unsetenv("SPOTTER_TEST_VLM_KEY");
}

TEST_CASE("learning with a VLM judge: failed episodes again, told of the first attempt, and the judge's own drafts",
          "[eval][vlm][lessons]") {
  std::mutex m;
  std::vector<bool> judge_told;  // per judge call in order: whether its briefing told of an earlier attempt
  std::vector<std::string> drafting;
  std::string told_body;
  std::atomic<bool> drafting_broken{true};
  LoopbackServer server([&](const ServerRequest& r) {
    if (r.body.find("teach one GENERAL lesson") != std::string::npos) {
      const std::scoped_lock lock(m);
      drafting.push_back(r.body);
      if (drafting_broken) return reply(400, R"({"error":{"message":"the drafting model is not loaded"}})");
      return reply(200, chat_reply(R"({"nothing_general":false,"kind":"strategy",)"
                                   R"("title":"Look at the fingers before you trust a closed gripper",)"
                                   R"("applies_when":"A window after the gripper closed near the object.",)"
                                   R"("keywords":["closed on nothing","missed grasp","empty gripper","fingers",)"
                                   R"("no object between"],"conclusion":"A closed gripper can hold nothing.",)"
                                   R"("why":"Both attempts said ok while the fingers held nothing.",)"
                                   R"("how_to_apply":"Check the wrist camera for the object between the fingers.",)"
                                   R"("falsify":"An episode where the fingers closed on nothing and it succeeded."})"));
    }
    if (r.body.find(R"("model":"judge-double")") != std::string::npos && r.body.find("RISK") == std::string::npos &&
        r.body.find("Reply with OK.") == std::string::npos) {
      const std::scoped_lock lock(m);
      judge_told.push_back(r.body.find("A learning run: this episode was attempted before") != std::string::npos);
      if (judge_told.back() && told_body.empty()) told_body = r.body;
    }
    std::atomic<int> screener{0}, judge{0};
    return vlm_double(r, screener, judge);
  });
  const std::filesystem::path dir = test::fresh_temp_dir("vlm_run", "learn");
  std::filesystem::create_directories(dir);
  {
    std::ofstream set(dir / "learning.txt");
    set << "# purpose: learning\nPickLimeToPlate:195:0\nPickLimeToPlate:195:1\n";
  }
  EvalConfig c = vlm_config(server.url(), (dir / "unused").string());
  c.policy.missed_grasp = 1;  // every grasp misses; the judge says ok: both attempts fail
  c.policy.retry_by_chance = 0;
  c.episode.context = ContextPreset::short_context;  // one flag calls the judge
  c.episode.budget_factor = 0.3;
  LearnOptions options;
  options.set = (dir / "learning.txt").string();
  options.out = (dir / "out").string();
  // First with a drafting model that refuses: each failed call is reported, nothing is drafted, and the next run
  // asks again.
  auto broken = learn(c, options);
  if (!broken) FAIL(broken.error().message);
  REQUIRE(broken->draft_failures.size() == 2);
  CHECK_THAT(broken->draft_failures[0], Catch::Contains("PickLimeToPlate:195:0: HTTP 400"));
  CHECK(broken->drafts.empty());
  drafting_broken = false;
  auto report = learn(c, options);
  if (!report) FAIL(report.error().message);
  CHECK(report->draft_failures.empty());
  CHECK_FALSE(report->interrupted);
  CHECK(report->retried == std::vector<std::string>{"PickLimeToPlate:195:0", "PickLimeToPlate:195:1"});
  CHECK(report->rescued_by_retry.empty());
  CHECK(report->rejected.empty());
  {
    const std::scoped_lock lock(m);
    REQUIRE(drafting.size() == 4);  // exactly one per retried episode and run (the refused ones asked again)
    CHECK_THAT(drafting[2], Catch::Contains("pick up the green lime and place it on the white plate"));
    CHECK_THAT(drafting[2], Catch::Contains("The first attempt failed"));
    CHECK_THAT(drafting[2], Catch::Contains("the task failed"));  // both attempts' ends
    // The judge was called in both trials; only the retry's briefing told of the first attempt.
    const auto first_told = std::find(judge_told.begin(), judge_told.end(), true);
    CHECK(first_told != judge_told.begin());
    CHECK(first_told != judge_told.end());
    CHECK(std::find(first_told, judge_told.end(), false) == judge_told.end());
    // What it was told: the first attempt's flags, the judge's answers and the end, from its trace.
    CHECK_THAT(told_body, Catch::Contains("the screener flagged a window: "));
    CHECK_THAT(told_body, Catch::Contains("the judge answered: ok"));
    CHECK_THAT(told_body, Catch::Contains("the task failed"));
  }
  CHECK(report->draft_tokens.input_tokens == 2 * 120);  // the scripted server's count, summed
  // Both episodes drafted the same lesson: one file, its evidence both episodes, up the ladder to probable.
  REQUIRE(report->drafts.size() == 1);
  const std::string lesson_path = (dir / "out/inbox/look-at-the-fingers-before-you-trust-a-closed-gripper.md").string();
  CHECK(report->drafts[0] == lesson_path);
  const auto read_lesson = [&] {
    auto text = io::read_text(lesson_path, 1u << 20);
    REQUIRE(text);
    auto lesson = lessons::parse_lesson(*text, lesson_path);
    REQUIRE(lesson);
    return *lesson;
  };
  auto lesson = read_lesson();
  CHECK(lesson.evidence.size() == 2);
  CHECK(lesson.confidence == lessons::Confidence::probable);
  CHECK(lessons::load_library((dir / "out/inbox").string()).problems.empty());
  // Run again: the trials resume (nothing runs twice), and no drafting call is made again (drafting.txt).
  auto again = learn(c, options);
  REQUIRE(again);
  CHECK(again->retried.size() == 2);
  CHECK(again->drafts == report->drafts);  // reported from the ledger
  CHECK(read_lesson().evidence.size() == 2);
  {
    const std::scoped_lock lock(m);
    CHECK(drafting.size() == 4);
  }
  std::vector<std::filesystem::path> retries;
  for (const auto& entry : std::filesystem::directory_iterator(dir / "out/trials"))
    if (entry.path().filename().string().starts_with("retry-")) retries.push_back(entry.path());
  REQUIRE(retries.size() == 1);  // named by the episodes it holds
  auto lines = read_results((retries[0] / "results.jsonl").string());
  REQUIRE(lines);
  CHECK(lines->lines.size() == 2);
  std::filesystem::remove_all(dir);
}
