// The embedded MuJoCo world driven by a real policy server, supervised by the no-network screener and judge: the
// world's cameras and proprioception go to the server in its layout, its action chunks come back and run.
//
//   spotter_policy_server --npz http://HOST:PORT     the paper's Cosmos Policy / π0.5 servers (HTTP + NPZ)
//       [--queries K] [--dims 7|12] [--execute N]
//   spotter_policy_server --openpi ws://HOST:PORT    openpi's scripts/serve_policy.py (WebSocket + msgpack)
//       [--layout libero|droid|aloha|robotwin] [--cameras left,wrist] [--dims D] [--execute N]
//   common: [--task ID] [--seed S] [--episode N] [--timeout SECONDS] [--no-pace] [--trace FILE]
//   (--no-pace: the world runs as fast as it can instead of at the robot's 20 Hz)
//   OPENPI_API_KEY=... is sent as "Authorization: Api-Key ..." when set.
#include <spotter/backends/heuristic/tabletop_supervisor.hpp>
#include <spotter/backends/policy/http_npz_policy.hpp>
#include <spotter/backends/policy/openpi_policy.hpp>
#include <spotter/backends/sim/tabletop_env.hpp>
#include <spotter/codec/trace_jsonl.hpp>
#include <spotter/primitives/executor.hpp>
#include <spotter/runtime/adapters.hpp>
#include <spotter/spotter.hpp>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

using namespace spotter;

namespace {
int usage(const char* program, const std::string& why) {
  std::fprintf(stderr,
               "%s\nusage: %s --npz http://HOST:PORT [--queries K] [--dims 7|12] | --openpi ws://HOST:PORT [--layout "
               "L] [--cameras a,b] [--dims D]\n       [--execute N] [--task ID] [--seed S] [--episode N] [--timeout S] "
               "[--no-pace] [--trace FILE]\n",
               why.c_str(), program);
  return 2;
}
std::vector<std::string> split(std::string_view list) {
  std::vector<std::string> out;
  while (!list.empty()) {
    const auto comma = list.find(',');
    out.emplace_back(list.substr(0, comma));
    list = comma == std::string_view::npos ? std::string_view() : list.substr(comma + 1);
  }
  return out;
}
}  // namespace

int main(int argc, char** argv) {
  std::string npz_url, openpi_url, layout = "libero", task_id = "PickLimeToPlate", trace_path = "policy_trace.jsonl";
  std::vector<std::string> cameras;
  std::uint64_t seed = 500, episode = 0;
  int queries = 1, dims = 7;
  std::optional<int> execute;
  double timeout_s = 30;
  bool pace = true;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    const bool has_value = i + 1 < argc;
    if (arg == "--npz" && has_value)
      npz_url = argv[++i];
    else if (arg == "--openpi" && has_value)
      openpi_url = argv[++i];
    else if (arg == "--layout" && has_value)
      layout = argv[++i];
    else if (arg == "--cameras" && has_value)
      cameras = split(argv[++i]);
    else if (arg == "--queries" && has_value)
      queries = std::atoi(argv[++i]);
    else if (arg == "--dims" && has_value)
      dims = std::atoi(argv[++i]);
    else if (arg == "--execute" && has_value)
      execute = std::atoi(argv[++i]);
    else if (arg == "--task" && has_value)
      task_id = argv[++i];
    else if (arg == "--seed" && has_value)
      seed = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--episode" && has_value)
      episode = std::strtoull(argv[++i], nullptr, 10);
    else if (arg == "--timeout" && has_value)
      timeout_s = std::atof(argv[++i]);
    else if (arg == "--no-pace")
      pace = false;
    else if (arg == "--trace" && has_value)
      trace_path = argv[++i];
    else
      return usage(argv[0], fmt::format("unknown argument {}", arg));
  }
  if (npz_url.empty() == openpi_url.empty()) return usage(argv[0], "give one of --npz URL or --openpi URL");
  if (dims < 7 || queries < 1 || queries > 32 || timeout_s <= 0) return usage(argv[0], "--dims >= 7, --queries 1..32");
  auto task = sim::find_task(task_id);
  if (!task) return usage(argv[0], task.error().message);

  const std::uint64_t env_seed = sim::environment_seed(seed, episode);
  auto world = sim::TabletopWorld::create(*task, env_seed);
  if (!world) return std::fprintf(stderr, "%s\n", world.error().describe().c_str()), 1;
  asio::io_context context;
  RealClock clock(context);
  asio::thread_pool physics(1);  // physics and rendering (one GL thread)
  sim::EnvOptions env_options;
  env_options.pace_robot_time = pace;
  sim::TabletopEnv<RealClock> environment(**world, clock, physics, env_options);
  const auto config = make_config({.task_id = task->id,
                                   .instruction = task->instruction,
                                   .step_budget = static_cast<std::int64_t>(task->official_steps * 1.8)});

  // The policy server's client, behind the one Policy interface the runtime sees.
  transport::HttpClient http(context.get_executor());
  std::optional<policy::HttpNpzPolicy<RealClock>> npz;
  std::optional<policy::OpenpiPolicy> openpi;
  std::unique_ptr<AnyPolicy> policy;
  Trace trace;
  int calls = 0, server_timed = 0;
  double round_trip_s = 0, server_s = 0;
  auto into_trace = policy::policy_attempts_into(trace, clock);
  auto tally = [&](const policy::PolicyAttempt& a) {
    into_trace(a);  // every attempt an http_attempt event, as in an evaluation's traces
    if (!a.error.empty()) return std::fprintf(stderr, "  policy attempt failed: %s\n", a.error.c_str()), void();
    ++calls;
    if (a.server_time && !a.server_time_exceeds()) {  // the client's share only where the server's time fits in
      ++server_timed;
      round_trip_s += to_seconds(a.round_trip);
      server_s += to_seconds(*a.server_time);
    } else if (a.server_time) {
      std::fprintf(stderr, "  the server reports %.1f ms, more than the %.1f ms round trip\n",
                   1e3 * to_seconds(*a.server_time), 1e3 * to_seconds(a.round_trip));
    }
  };
  if (!npz_url.empty()) {
    policy::HttpNpzOptions o;
    o.base_url = npz_url;
    o.num_queries = queries;
    o.action_dims = dims;
    o.execute_steps = execute.value_or(config.chunk_steps);
    o.timeout = from_seconds(timeout_s);
    o.seed = env_seed;
    if (cameras.size() == 3) {
      o.primary_camera = cameras[0];
      o.secondary_camera = cameras[1];
      o.wrist_camera = cameras[2];
    }
    npz.emplace(http, clock, o);
    npz->observe_attempts(tally);
    auto healthy = run_to_completion(clock, npz->health());
    if (!healthy || !*healthy)
      return std::fprintf(stderr, "%s does not answer /health\n", transport::redact_url(npz_url).c_str()), 1;
    policy = std::make_unique<PolicyRef<policy::HttpNpzPolicy<RealClock>>>(*npz);
  } else {
    auto parsed = policy::parse_openpi_layout(layout);
    if (!parsed) return usage(argv[0], parsed.error().message);
    policy::OpenpiOptions o;
    o.url = openpi_url;
    o.layout = *parsed;
    o.cameras = cameras.empty() ? std::vector<std::string>{"left", "wrist", "right"} : cameras;
    o.action_dims = dims;
    o.execute_steps = execute.value_or(5);
    o.timeout = from_seconds(timeout_s);
    if (const char* key = std::getenv("OPENPI_API_KEY")) o.api_key = key;
    openpi.emplace(clock, o);
    openpi->observe_attempts(tally);
    auto connected = run_to_completion(clock, openpi->connect());
    if (!connected || !*connected)
      return std::fprintf(stderr, "%s: %s\n", openpi_url.c_str(),
                          (!connected ? connected.error() : connected->error()).describe().c_str()),
             1;
    std::printf("openpi server metadata: %s\n", openpi->metadata().c_str());
    policy = std::make_unique<PolicyRef<policy::OpenpiPolicy>>(*openpi);
  }

  heuristic::TelemetryScreener screener;
  heuristic::VisionJudge judge;
  PrimitiveExecutor<sim::TabletopEnv<RealClock>> executor(environment, sim::executor_limits(*task));
  sim::TabletopOracle oracle(**world);
  auto done = [&] { return oracle.task_succeeded(); };
  std::printf("%s:%llu:%llu driven by %s\n", task->id.c_str(), static_cast<unsigned long long>(seed),
              static_cast<unsigned long long>(episode),
              transport::redact_url(npz_url.empty() ? openpi_url : npz_url).c_str());
  auto result = run_to_completion(clock, run_episode(clock, Robot{environment, *policy},
                                                     Supervision{screener, judge, executor}, done, config, trace));
  if (openpi) (void)run_to_completion(clock, openpi->close());
  if (!result) return std::fprintf(stderr, "the episode did not run: %s\n", result.error().describe().c_str()), 1;
  std::printf("success: %s (%s), %lld steps, %.1f s, %d repairs\n", oracle.task_succeeded() ? "yes" : "no",
              std::string(to_string(result->end_reason)).c_str(), static_cast<long long>(result->steps_used),
              result->summary.wall_s, result->summary.repairs);
  if (!result->end_detail.empty()) std::printf("  %s\n", result->end_detail.c_str());
  if (server_timed > 0)
    std::printf(
        "policy server: %d inferences, round trip %.1f ms, server %.1f ms, client + network %.1f ms (means "
        "of the %d the server timed)\n",
        calls, 1e3 * round_trip_s / server_timed, 1e3 * server_s / server_timed,
        1e3 * (round_trip_s - server_s) / server_timed, server_timed);
  std::ofstream out(trace_path);
  write_jsonl(out, trace, fmt::format("{}:{}:{}", task->id, seed, episode));
  std::size_t http_attempts = 0;
  for (const TraceEvent& e : trace.events()) http_attempts += e.kind == EventKind::http_attempt ? 1 : 0;
  std::printf("trace: %s (%zu events, %zu http attempts)\n", trace_path.c_str(), trace.events().size(), http_attempts);
  // An episode the policy server failed is a failed run: a script or CI that runs this must see it.
  return result->end_reason == EndReason::policy_failure ? 3 : 0;
}
