// The evaluation driving the embedded world with a policy server: the fixture servers of tests/policy (numpy's
// HTTP + NPZ server, an openpi server from websockets and msgpack), started here on 127.0.0.1. The world's cameras
// and proprioception go to the server; its actions come back and are executed; each call's round trip and the
// server's own time land in the trace and the result line.
#include <unistd.h>

#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>

#include "policy/python_server.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/summary.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {

std::string policy_run_dir(const std::string& name) { return spotter::test::fresh_temp_dir("policy_run", name); }

int policy_attempts_in(const std::string& trace_path, std::string_view words) {
  std::ifstream trace(trace_path);
  int n = 0;
  for (std::string line; std::getline(trace, line);)
    if (line.find(R"("kind":"http_attempt")") != std::string::npos && line.find("policy ") != std::string::npos &&
        line.find(words) != std::string::npos)
      ++n;
  return n;
}

}  // namespace

TEST_CASE("episodes driven by an HTTP + NPZ policy server record every call and the server's own time",
          "[eval][policy]") {
  test::PythonServer server("npz_policy_server.py");
  const std::string dir = policy_run_dir("npz");
  EvalConfig c;
  c.run.arms = {Arm::alone, Arm::spotter};
  c.run.out = dir;
  c.policy.kind = eval::PolicyKind::http_npz;
  c.policy.url = server.http("/timed");  // the server reports its own measured time
  c.policy.num_queries = 2;
  c.episode.budget_factor = 0.2;  // 60 steps: in real time, paced at 20 Hz like the robot
  REQUIRE(preflight(c));
  auto report = run_evaluation(c, grid_set({"PickLimeToPlate"}, 500, 1), RunOptions{});
  REQUIRE(report);
  if (report->failure) FAIL(report->failure->message);
  auto file = read_results(report->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 2);
  for (const auto& l : file->lines) {
    CAPTURE(to_string(l.arm), l.end, l.end_detail);
    CHECK(l.end != "policy_failure");
    CHECK(l.steps > 0);
    REQUIRE(l.inferences > 0);
    CHECK(l.inference_server_s > 0);
    CHECK(l.inference_s > l.inference_server_s);  // round trips include the server's time
    CHECK(policy_attempts_in(dir + "/" + l.trace, "HTTP 200") == l.inferences);
    CHECK(policy_attempts_in(dir + "/" + l.trace, "ms, server ") == l.inferences);
  }
  const std::string table = render(summarize_results(file->lines, task_family, task_families()));
  CHECK_THAT(table, Catch::Contains("Policy server"));
  CHECK_THAT(table, Catch::Contains("client+net (ms)"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("overlapped episodes send the frozen prefix to a server that declares rtc_prefix, and only to it",
          "[eval][policy][rtc]") {
  test::PythonServer server("npz_policy_server.py");
  for (const char* mode : {"rtc", "ok"}) {
    CAPTURE(mode);
    const std::string dir = policy_run_dir(std::string("overlap-") + mode);
    EvalConfig c;
    c.run.arms = {Arm::alone};
    c.run.out = dir;
    c.policy.kind = eval::PolicyKind::http_npz;
    c.policy.url = server.http(std::string("/") + mode);
    c.episode.budget_factor = 0.2;  // 60 steps, three or four chunks of 16
    c.episode.overlap.enabled = true;
    REQUIRE(preflight(c));
    auto report = run_evaluation(c, grid_set({"PickLimeToPlate"}, 500, 1), RunOptions{});
    REQUIRE(report);
    if (report->failure) FAIL(report->failure->message);
    auto file = read_results(report->results_path);
    REQUIRE(file);
    REQUIRE(file->lines.size() == 1);
    const ResultLine& l = file->lines.front();
    CAPTURE(l.end, l.end_detail);
    CHECK(l.end != "policy_failure");
    std::ifstream trace(dir + "/" + l.trace);
    int overlapped = 0, conditioned = 0;
    for (std::string line; std::getline(trace, line);) {
      if (line.find(R"("overlapped":true)") == std::string::npos) continue;
      ++overlapped;
      if (line.find("conditioned on them") != std::string::npos) ++conditioned;
    }
    CHECK(overlapped >= 2);
    // Every overlapped call carried the prefix to the declaring server (the fixture refuses it elsewhere).
    CHECK(conditioned == (std::string_view(mode) == "rtc" ? overlapped : 0));
    CHECK(policy_attempts_in(dir + "/" + l.trace, "HTTP 200") == l.inferences);
    std::filesystem::remove_all(dir);
  }
}

TEST_CASE("episodes driven by an openpi server through the LIBERO layout", "[eval][policy]") {
  test::PythonServer server("openpi_server.py");
  const std::string dir = policy_run_dir("openpi");
  EvalConfig c;
  c.run.arms = {Arm::alone};
  c.run.out = dir;
  c.policy.kind = eval::PolicyKind::openpi;
  c.policy.url = server.ws("/libero/ok");
  c.policy.layout = "libero";
  c.policy.cameras = {"left", "wrist"};
  c.policy.execute_steps = 5;
  c.episode.budget_factor = 0.2;  // 52 steps
  REQUIRE(preflight(c));
  auto report = run_evaluation(c, grid_set({"OpenDrawer"}, 500, 1), RunOptions{});
  REQUIRE(report);
  if (report->failure) FAIL(report->failure->message);
  auto file = read_results(report->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 1);
  const ResultLine& l = file->lines.front();
  CAPTURE(l.end, l.end_detail);
  CHECK(l.end != "policy_failure");
  REQUIRE(l.inferences > 0);
  // 5 of each 10-step chunk executed, the last one cut by the budget.
  CHECK(l.steps > 5 * static_cast<std::int64_t>(l.inferences - 1));
  CHECK(l.steps <= 5 * static_cast<std::int64_t>(l.inferences));
  CHECK(l.inference_server_s == Approx(0.01725 * l.inferences).margin(1e-4));  // 17.25 ms a call, as reported
  CHECK(policy_attempts_in(dir + "/" + l.trace, "server 17.2 ms") == l.inferences);
  std::filesystem::remove_all(dir);
}

TEST_CASE(
    "a policy server that fails ends its episodes with policy_failure and the run goes on and an absent one is "
    "named before any episode",
    "[eval][policy]") {
  test::PythonServer server("npz_policy_server.py");
  const std::string dir = policy_run_dir("failing");
  EvalConfig c;
  c.run.arms = {Arm::alone};
  c.run.out = dir;
  c.policy.kind = eval::PolicyKind::http_npz;
  c.policy.url = server.http("/unavailable");  // healthy, but every inference answers 503
  REQUIRE(preflight(c));
  auto report = run_evaluation(c, grid_set({"PickLimeToPlate", "OpenDrawer"}, 500, 1), RunOptions{});
  REQUIRE(report);
  CHECK_FALSE(report->failure.has_value());
  auto file = read_results(report->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 2);
  for (const auto& l : file->lines) {
    CHECK(l.end == "policy_failure");
    CHECK_THAT(l.end_detail, Catch::Contains("HTTP 503"));
    CHECK_FALSE(l.success);
    CHECK(l.http_attempts == 2);  // the one retry
    CHECK(l.http_failures == 2);
    CHECK(l.infra_failure);  // the server's fault, not the policy's: out of the rates, and run again
  }
  CHECK(report->infra_failures == 2);
  auto summary = summarize_results(file->lines, task_family, task_families());
  CHECK(summary.infra_failures == 2);
  CHECK(summary.arms.empty());  // no rate from lines that say nothing of the policy
  CHECK_THAT(render(summary), Catch::Contains("2 episode(s) were cut short by a server"));
  std::filesystem::remove_all(dir);

  // A server that comes back: the same command runs the cut-short episodes again and their lines replace them.
  const std::string again = policy_run_dir("restarted");
  c.run.out = again;
  c.policy.url = server.http("/down4");  // two episodes of two attempts each get 503, then it answers
  auto first = run_evaluation(c, grid_set({"PickLimeToPlate", "OpenDrawer"}, 500, 1), RunOptions{});
  REQUIRE(first);
  CHECK(first->infra_failures == 2);
  auto second = run_evaluation(c, grid_set({"PickLimeToPlate", "OpenDrawer"}, 500, 1), RunOptions{});
  REQUIRE(second);
  CHECK(second->skipped == 0);  // an infrastructure failure is not done
  CHECK(second->ran == 2);
  CHECK(second->infra_failures == 0);
  auto merged = merge_results({second->results_path});
  REQUIRE(merged);
  REQUIRE(merged->size() == 2);  // four lines in the file, the reruns' two win
  for (const auto& l : *merged) CHECK_FALSE(l.infra_failure);
  auto third = run_evaluation(c, grid_set({"PickLimeToPlate", "OpenDrawer"}, 500, 1), RunOptions{});
  REQUIRE(third);
  CHECK(third->skipped == 2);
  CHECK(third->ran == 0);
  std::filesystem::remove_all(again);

  c.policy.url = "http://127.0.0.1:1";  // nothing listens on port 1
  auto absent = preflight(c);
  REQUIRE_FALSE(absent);
  CHECK_THAT(absent.error().message, Catch::Contains("the policy server does not answer"));
  CHECK_THAT(absent.error().message, Catch::Contains("http://127.0.0.1:1"));
  c.policy.kind = eval::PolicyKind::openpi;
  c.policy.url = "ws://127.0.0.1:1/";
  auto absent_ws = preflight(c);
  REQUIRE_FALSE(absent_ws);
  CHECK_THAT(absent_ws.error().message, Catch::Contains("ws://127.0.0.1:1"));
}
