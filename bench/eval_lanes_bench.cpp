// Lanes as coroutines: L VLM-supervised episodes in flight on one io_context against a loopback server that takes
// a fixed time per answer (1 s by default) should take about as long as the longest of them alone.
//
//   spotter_eval_lanes_bench [--lanes 64] [--answer-ms 1000]
//
// It runs L episodes of the embedded world (arm "spotter", the screener and judge on the server), finds the
// longest, runs that one alone, and prints the ratio makespan(L lanes) / time(longest alone). The server is a TEST
// DOUBLE of vLLM: it answers every screening with a low risk and every judge call with "ok", after the delay.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>
#include <thread>

#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/run.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {
testing::ServerReply answer(const testing::ServerRequest& request, std::chrono::milliseconds delay) {
  std::this_thread::sleep_for(delay);  // the model's service time (a benchmark, not a test)
  const bool screener = request.body.find(R"("model":"screener-double")") != std::string::npos;
  std::string body = R"({"choices":[{"index":0,"message":{"role":"assistant","content":)";
  append_json_string(body, screener ? "RISK: 2 nothing unusual" : R"({"verdict":"ok","diagnosis":"fine"})");
  body += R"(}}],"usage":{"prompt_tokens":1000,"completion_tokens":8}})";
  testing::ServerReply reply;
  reply.body = std::move(body);
  return reply;
}

double run_seconds(EvalConfig c, const std::vector<EpisodeId>& set, const std::string& out,
                   std::vector<ResultLine>& lines) {
  std::filesystem::remove_all(out);
  c.run.out = out;
  RunOptions options;
  options.write_traces = false;
  const auto start = std::chrono::steady_clock::now();
  auto report = run_evaluation(c, set, options);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (!report || report->failure) {
    std::fprintf(stderr, "the run failed: %s\n", (!report ? report.error() : *report->failure).message.c_str());
    std::exit(1);
  }
  lines = read_results(report->results_path)->lines;
  return seconds;
}
}  // namespace

int main(int argc, char** argv) {
  int lanes = 64;
  int answer_ms = 1000;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string_view flag = argv[i];
    if (flag == "--lanes")
      lanes = std::atoi(argv[i + 1]);
    else if (flag == "--answer-ms")
      answer_ms = std::atoi(argv[i + 1]);
  }
  if (lanes < 1 || lanes > 256 || answer_ms < 0)
    return std::fprintf(stderr, "usage: %s [--lanes 1..256] [--answer-ms N]\n", argv[0]), 2;
  const auto delay = std::chrono::milliseconds(answer_ms);
  testing::LoopbackServer server([&](const testing::ServerRequest& r) { return answer(r, delay); });

  EvalConfig c;
  c.run.arms = {Arm::spotter};
  c.run.lanes = lanes;
  c.supervisor.kind = eval::SupervisorKind::vlm;
  c.supervisor.vlm.urls = {server.url()};
  c.supervisor.vlm.model = "judge-double";
  c.supervisor.vlm.screener_model = "screener-double";
  std::vector<std::string> tasks{"PickLimeToPlate", "PickCubeToPlate", "PickCanToPlate", "OpenDrawer"};
  auto set = grid_set(tasks, 500, (lanes + 3) / 4);
  set.resize(static_cast<std::size_t>(lanes));
  const std::string dir =
      std::filesystem::temp_directory_path() / ("spotter_lanes_bench_" + std::to_string(::getpid()));

  std::vector<ResultLine> many, one;
  const double all_s = run_seconds(c, set, dir + "/many", many);
  const ResultLine* longest = &many.front();
  double windows = 0;
  for (const auto& l : many) {
    if (l.wall_s > longest->wall_s) longest = &l;
    windows += l.screened_windows;
  }
  c.run.lanes = 1;
  const double alone_s = run_seconds(c, {longest->id()}, dir + "/one", one);
  std::filesystem::remove_all(dir);
  std::printf("%d episodes on %d coroutine lanes, server answer %d ms: %.1f s (%.1f screened windows per episode)\n",
              lanes, lanes, answer_ms, all_s, windows / static_cast<double>(many.size()));
  std::printf("the longest of them (%s, %d windows) alone: %.1f s\n", longest->id().name().c_str(),
              one.front().screened_windows, alone_s);
  std::printf("ratio makespan / longest alone: %.2f (1.00 = the lanes cost nothing)\n", all_s / alone_s);
  return 0;
}
