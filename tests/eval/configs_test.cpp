// Every config the project ships runs against what it names, on one episode of its own set: the embedded world,
// `spotter serve-world`'s served world, the fixture policy servers (numpy's HTTP + NPZ, an openpi server) and a
// loopback TEST DOUBLE of a VLM server speaking chat completions and the Responses API. Only the servers' URLs,
// the output directory and the set's size are changed; everything else is the file's.
#include <unistd.h>

#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>

#include "policy/python_server.hpp"
#include "spotter/backends/simservice/world_server.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/run.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::eval;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {

/// TEST DOUBLE of a VLM server: a chat-completions screener that finds nothing, and a judge (chat or Responses)
/// that says ok. Enough for the config to run; the supervision itself is tested in vlm_run_test.cpp.
ServerReply configs_vlm_double(const ServerRequest& request) {
  ServerReply r;
  std::string text = request.body.find("RISK: <integer") != std::string::npos
                         ? "RISK: 0\nWHY: nothing is wrong"
                         : R"({"verdict":"ok","diagnosis":"fine"})";
  std::string quoted;
  append_json_string(quoted, text);
  if (request.target == "/v1/chat/completions") {
    r.body = R"({"choices":[{"index":0,"message":{"role":"assistant","content":)" + quoted +
             R"(}}],"usage":{"prompt_tokens":10,"completion_tokens":2}})";
  } else if (request.target == "/v1/responses") {
    r.body = R"({"id":"resp_1","status":"completed","output":[{"type":"message","content":[{"type":"output_text",)"
             R"("text":)" +
             quoted + R"(}]}],"usage":{"input_tokens":10,"output_tokens":2}})";
  } else {
    r.status = 404;
    r.body = "{}";
  }
  return r;
}

}  // namespace

TEST_CASE("every shipped config runs one episode against what it names", "[eval][configs]") {
  test::PythonServer npz("npz_policy_server.py");
  test::PythonServer openpi("openpi_server.py");
  LoopbackServer vlm(configs_vlm_double);
  simservice::WorldServerOptions world_options;
  world_options.max_sessions = 4;
  auto world = simservice::WorldServer::start(world_options);
  REQUIRE(world.has_value());
  ::setenv("OPENAI_API_KEY", "sk-test-double", 1);  // what vlm-responses.toml names

  int ran = 0;
  for (const auto& entry : std::filesystem::directory_iterator(SPOTTER_CONFIGS)) {
    if (entry.path().extension() != ".toml") continue;
    const std::string name = entry.path().filename().string();
    INFO(name);
    // A config's paths are relative to where `spotter run` starts: the checkout's root for the shipped ones.
    const auto here = std::filesystem::current_path();
    std::filesystem::current_path(std::filesystem::path(SPOTTER_CONFIGS).parent_path());
    auto loaded = load_config(entry.path().string());
    std::filesystem::current_path(here);
    if (!loaded) FAIL(loaded.error().message);
    EvalConfig c = *loaded;
    if (c.world.kind == eval::WorldKind::remote) {
      c.world.url = (*world)->url();
      c.world.oracle_url = (*world)->oracle_url();
    }
    if (c.policy.kind == eval::PolicyKind::http_npz) c.policy.url = npz.http("/ok");
    if (c.policy.kind == eval::PolicyKind::openpi) c.policy.url = openpi.ws("/" + c.policy.layout + "/ok");
    if (c.supervisor.kind == eval::SupervisorKind::vlm)
      for (auto& url : c.supervisor.vlm.urls) url = vlm.url();
    c.run.out = (std::filesystem::temp_directory_path() / ("spotter_configs_" + std::to_string(::getpid()))).string();
    std::filesystem::remove_all(c.run.out);
    auto set = load_set(c, c.run.set);
    REQUIRE(set.has_value());
    set->resize(1);
    REQUIRE(preflight(c));
    RunOptions options;
    options.write_traces = false;
    auto report = run_evaluation(c, *set, options);
    REQUIRE(report.has_value());
    if (report->failure) FAIL(report->failure->message);
    CHECK(report->ran == c.run.arms.size());
    CHECK(report->infra_failures == 0);
    std::filesystem::remove_all(c.run.out);
    ++ran;
  }
  ::unsetenv("OPENAI_API_KEY");
  CHECK(ran >= 8);  // every file in configs/
}
