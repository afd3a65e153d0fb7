// The embedded world supervised by real VLMs: the scripted policy on the MuJoCo tabletop, the VLM screener and
// the VLM judge over a vLLM / llama.cpp / Ollama chat-completions server (one or more replicas), in real time.
// The screener and judge come from the same factory an evaluation uses (eval::make_supervisor).
//
//   SPOTTER_VLM_BASE_URLS=http://127.0.0.1:8000[,http://127.0.0.1:8001,...]   (required)
//   SPOTTER_VLM_MODEL=Qwen/Qwen3-VL-8B-Instruct                                (required)
//   SPOTTER_VLM_SCREENER_MODEL=...       (default: the same model)
//   SPOTTER_VLM_THINKING=chat_template_kwargs|reasoning_effort_none|none  (how thinking is switched off, as
//       supervisor.thinking in a config: vLLM and llama.cpp, Ollama, a model without thinking; default the first)
//   SPOTTER_VLM_API_KEY=... or SPOTTER_VLM_KEY_FILE=/path (optional; never printed)
//   spotter_vlm_supervision [--task ID] [--episode N] [--seed S] [--no-pace] [--trace FILE]
#include <spotter/backends/policy/scripted_tabletop_policy.hpp>
#include <spotter/backends/sim/tabletop_env.hpp>
#include <spotter/backends/vlm/chat.hpp>
#include <spotter/codec/trace_jsonl.hpp>
#include <spotter/eval/backends.hpp>
#include <spotter/primitives/executor.hpp>
#include <spotter/spotter.hpp>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <string_view>

using namespace spotter;

namespace {
int usage(const char* program, const std::string& why) {
  std::fprintf(stderr,
               "%s\nusage: SPOTTER_VLM_BASE_URLS=http://host:port[,...] SPOTTER_VLM_MODEL=name %s [--task ID] "
               "[--episode N] [--seed S] [--no-pace] [--trace FILE]\n",
               why.c_str(), program);
  return 2;
}
std::string env(const char* name, std::string fallback = {}) {
  const char* v = std::getenv(name);
  return v != nullptr && *v != '\0' ? std::string(v) : fallback;
}
}  // namespace

int main(int argc, char** argv) {
  std::string task_id = "PickCubeToPlate", trace_path = "vlm_trace.jsonl";
  std::uint64_t seed = 500, episode = 0;
  bool pace = true;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--task" && i + 1 < argc)
      task_id = argv[++i];
    else if (arg == "--episode" && i + 1 < argc)
      episode = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--seed" && i + 1 < argc)
      seed = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--trace" && i + 1 < argc)
      trace_path = argv[++i];
    else if (arg == "--no-pace")
      pace = false;
    else
      return usage(argv[0], fmt::format("unknown argument {}", arg));
  }
  const std::string urls = env("SPOTTER_VLM_BASE_URLS"), model = env("SPOTTER_VLM_MODEL");
  if (urls.empty() || model.empty()) return usage(argv[0], "SPOTTER_VLM_BASE_URLS and SPOTTER_VLM_MODEL are required");
  auto replicas = vlm::ReplicaPool::parse(urls);
  if (!replicas) return usage(argv[0], "SPOTTER_VLM_BASE_URLS: " + replicas.error().message);
  auto key = vlm::load_api_key("SPOTTER_VLM_API_KEY", env("SPOTTER_VLM_KEY_FILE"));
  if (!key) return usage(argv[0], key.error().message);
  const auto thinking = from_string<vlm::ThinkingOff>(env("SPOTTER_VLM_THINKING", "chat_template_kwargs"));
  if (!thinking) return usage(argv[0], "SPOTTER_VLM_THINKING must be " + choices_text<vlm::ThinkingOff>());
  auto task = sim::find_task(task_id);
  if (!task) return usage(argv[0], task.error().message);

  const std::uint64_t env_seed = sim::environment_seed(seed, episode);
  auto world = sim::TabletopWorld::create(*task, env_seed);
  if (!world) return std::fprintf(stderr, "%s\n", world.error().describe().c_str()), 1;
  asio::io_context context;
  RealClock clock(context);
  asio::thread_pool pool(1);     // physics and rendering (one GL thread)
  asio::thread_pool encoder(1);  // montages and JPEG, off the io_context thread
  sim::EnvOptions env_options;
  env_options.pace_robot_time = pace;
  sim::TabletopEnv<RealClock> environment(**world, clock, pool, env_options);
  policy::ScriptedTabletopPolicy policy(**world, env_seed + 7);

  const auto config = make_config({.task_id = task->id,
                                   .instruction = task->instruction,
                                   .step_budget = static_cast<std::int64_t>(task->official_steps * 1.8)});
  transport::HttpClient http(context.get_executor());
  eval::SupervisorSettings settings;
  settings.kind = eval::SupervisorKind::vlm;
  settings.vlm.model = model;
  settings.vlm.screener_model = env("SPOTTER_VLM_SCREENER_MODEL");
  settings.vlm.thinking = *thinking;
  const ExecutorLimits limits = sim::executor_limits(*task);
  Trace trace;
  eval::SupervisorRequest request{.env_seed = env_seed,
                                  .session = fmt::format("{}:{}:{}", task->id, seed, episode),
                                  .context = config.context,
                                  .layout = sim::vlm_montage_layout(**world),  // labelled tiles, objects >= 24 px
                                  .cameras = {},
                                  .workspace = limits.workspace,
                                  .trace = trace,
                                  .instruction = task->instruction,
                                  .lessons = nullptr,  // or a library: lessons::read_library("lessons/tabletop")
                                  .choices = {},
                                  .exemplar = nullptr,
                                  .earlier_attempt = {}};
  for (const char* camera : sim::TabletopWorld::cameras) request.cameras.push_back(CameraInfo{camera, 128, 128});
  auto supervisor =
      eval::make_supervisor(settings, clock, request, eval::Services{&http, &*replicas, &encoder, *key, ""});
  if (!supervisor) return usage(argv[0], supervisor.error().message);

  PrimitiveExecutor<sim::TabletopEnv<RealClock>> executor(environment, limits);
  sim::TabletopOracle oracle(**world);
  auto done = [&] { return oracle.task_succeeded(); };
  std::printf("%s:%llu:%llu with %s on %zu replica(s)\n", task->id.c_str(), static_cast<unsigned long long>(seed),
              static_cast<unsigned long long>(episode), model.c_str(), replicas->size());
  auto result =
      run_to_completion(clock, run_episode(clock, Robot{environment, policy},
                                           Supervision{(*supervisor)->screener(), (*supervisor)->judge(), executor},
                                           done, config, trace));
  if (!result) return std::fprintf(stderr, "the episode did not run: %s\n", result.error().describe().c_str()), 1;
  std::printf("success: %s (%s), %.1f s, %d judge calls, %d repairs, %lld tokens\n",
              oracle.task_succeeded() ? "yes" : "no", std::string(to_string(result->end_reason)).c_str(),
              result->summary.wall_s, result->summary.judge_calls, result->summary.repairs,
              static_cast<long long>(result->summary.tokens.total()));
  for (const auto& r : replicas->stats(clock.now()))
    std::printf("  replica %s: %lld requests, %lld failures (%lld client errors)\n", r.base_url.c_str(),
                static_cast<long long>(r.requests), static_cast<long long>(r.failures),
                static_cast<long long>(r.client_errors));
  std::ofstream out(trace_path);
  write_jsonl(out, trace, request.session);
  std::printf("trace: %s\n", trace_path.c_str());
  return 0;
}
