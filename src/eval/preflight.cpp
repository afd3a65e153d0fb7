// Before any episode: the set, its tasks against the world, and every configured server asked whether it answers.
#include "spotter/eval/run.hpp"

#include "episode.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <optional>

#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/backends/policy/openpi_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/backends/vlm/chat.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/transport/url.hpp"
#include "spotter/version.hpp"
namespace spotter::eval {

using namespace detail;

std::string task_family(const std::string& task) {
  auto spec = sim::find_task(task);
  if (spec && spec->arms == 2) return "bimanual";
  return spec && spec->kind == sim::TaskKind::pick_place ? "pick-and-place" : "mechanism";
}

const std::vector<std::string>& task_families() {
  static const std::vector<std::string> order{"pick-and-place", "mechanism", "bimanual"};
  return order;
}

/// A simulator service's /v1/info, fetched before any episode.
result<simservice::WorldInfo> service_info(const EvalConfig& c) {
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor());
  auto info = run_to_completion(clock, simservice::fetch_info(http, clock, c.world.url, std::chrono::seconds(30)));
  if (!info || !*info)
    return fail(errc::unavailable,
                fmt::format("the simulator service does not answer:\n  {}: {}", transport::redact_url(c.world.url),
                            printable_excerpt(!info ? info.error().message : (*info).error().message, 300)));
  return std::move(*info);
}

result<void> check_tasks(const EvalConfig& c, const std::vector<EpisodeId>& set) {
  if (c.world.kind != WorldKind::remote) {
    for (const auto& id : set)
      if (auto spec = sim::find_task(id.task); !spec) return unexpected{spec.error()};
    return ok();
  }
  auto info = service_info(c);
  if (!info) return unexpected{info.error()};
  for (const auto& id : set)
    if (std::none_of(info->tasks.begin(), info->tasks.end(), [&](const auto& t) { return t.id == id.task; }))
      return fail(errc::invalid_input,
                  fmt::format("the simulator service ({}) has no task \"{}\"", info->simulator, id.task));
  if (c.policy.kind == PolicyKind::scripted) {  // the stand-in reads the embedded world's privileged state
    if (!info->truth)
      return fail(errc::invalid_input,
                  fmt::format("policy.kind = \"scripted\" needs the embedded world's privileged state, which the "
                              "simulator service ({}) does not serve: use `spotter serve-world`, or a policy server",
                              info->simulator));
    for (const auto& id : set)
      if (auto spec = sim::find_task(id.task); !spec) return unexpected{spec.error()};
  }
  if (info->truth)
    for (const auto& camera : info->cameras)
      if (camera.width != c.world.image_px || camera.height != c.world.image_px)
        return fail(errc::invalid_input,
                    fmt::format("the served world renders {} at {}x{} px, world.image_px is {}: "
                                "start `spotter serve-world --image-px {}`",
                                camera.name, camera.width, camera.height, c.world.image_px, c.world.image_px));
  return ok();
}

/// The simulator service answers on both ports: /v1/info, and the oracle port with a JSON error for no session.
result<void> world_preflight(const EvalConfig& c) {
  if (c.world.kind != WorldKind::remote) return ok();
  if (auto info = service_info(c); !info) return unexpected{info.error()};
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor());
  transport::HttpRequest request;
  request.method = "GET";
  request.url = c.world.oracle_url + "/v1/sessions/preflight/success";
  request.timeout = std::chrono::seconds(30);
  auto response = run_to_completion(clock, http.send(request));
  std::string problem;
  if (!response || !*response)
    problem = !response ? response.error().message : (*response).error().message;
  else if ((**response).status != 404 || (**response).body.find("unknown_session") == std::string::npos)
    problem = fmt::format("HTTP {} where the oracle port answers 404 unknown_session", (**response).status);
  if (!problem.empty())
    return fail(errc::unavailable,
                fmt::format("the simulator service's oracle port does not answer:\n  {}: {}",
                            transport::redact_url(c.world.oracle_url), printable_excerpt(problem, 300)));
  return ok();
}

result<std::vector<EpisodeId>> load_set(const EvalConfig& config, const std::string& name) {
  const bool builtin =
      name == "builtin:tabletop-full" || name == "builtin:tabletop-quick" || name == "builtin:tabletop-learning";
  std::vector<std::string> tasks;
  if (builtin && config.world.kind == WorldKind::remote) {
    // The built-in sets are every task of the world the config names: a service's own list (`spotter serve-world`
    // serves the one-arm tasks only), so that a shipped config runs against what it names.
    auto info = service_info(config);
    if (!info) return unexpected{info.error()};
    for (const auto& t : info->tasks) tasks.push_back(t.id);
  } else {
    for (const auto& t : sim::builtin_tasks()) tasks.push_back(t.id);
  }
  if (name == "builtin:tabletop-full") return grid_set(tasks, 500, 16);
  if (name == "builtin:tabletop-quick") return grid_set(tasks, 500, 2);
  if (name == "builtin:tabletop-learning") return grid_set(tasks, 195, 16);  // the paper's learning seed
  if (name.rfind("builtin:", 0) == 0)
    return fail(errc::invalid_input,
                fmt::format("unknown built-in set \"{}\" (known: builtin:tabletop-quick, builtin:tabletop-full, "
                            "builtin:tabletop-learning)",
                            name));
  auto text = io::read_text(name, 16u << 20);
  if (!text) return unexpected{text.error()};
  (void)config;
  const bool remote = config.world.kind == WorldKind::remote;  // the service's tasks are checked against its /v1/info
  return parse_episode_set(*text, name, [remote](std::string_view task) -> result<void> {
    if (remote) return ok();
    if (auto spec = sim::find_task(task); !spec) return unexpected{spec.error()};
    return ok();
  });
}

/// The policy server answers: GET /health (http-npz), or a connection with its metadata frame (openpi).
result<void> policy_preflight(const EvalConfig& c) {
  if (c.policy.kind == PolicyKind::scripted) return ok();
  auto key = policy_api_key(c.policy);
  if (!key) return unexpected{key.error()};
  asio::io_context context;
  RealClock clock(context);
  result<void> answered =
      fail(errc::invalid_input, fmt::format("policy.kind \"{}\" has no preflight", to_string(c.policy.kind)));
  if (c.policy.kind == PolicyKind::http_npz) {
    transport::HttpClient http(context.get_executor());
    policy::HttpNpzOptions o;
    o.base_url = c.policy.url;
    o.timeout = std::chrono::seconds(30);
    policy::HttpNpzPolicy<RealClock> client(http, clock, o);
    auto outcome = run_to_completion(clock, client.health());
    answered = !outcome ? result<void>(unexpected{outcome.error()}) : *outcome;
  } else {
    policy::OpenpiOptions o;
    o.url = c.policy.url;
    o.api_key = *key;
    o.connect_timeout = std::chrono::seconds(30);
    policy::OpenpiPolicy client(clock, o);
    auto connect = [&]() -> task<result<void>> {
      auto connected = co_await client.connect();
      co_await client.close();
      co_return connected;
    };
    auto outcome = run_to_completion(clock, connect());
    answered = !outcome ? result<void>(unexpected{outcome.error()}) : *outcome;
  }
  if (!answered)
    return fail(errc::unavailable,
                fmt::format("the policy server does not answer:\n  {}: {}", transport::redact_url(c.policy.url),
                            printable_excerpt(answered.error().message, 300)));
  return ok();
}

result<void> preflight(const EvalConfig& c, std::vector<std::string>* warnings) {
  // A VLM judge asked for one example episode without a bank would run zero-shot without a word.
  const bool one_shot = c.episode.context == ContextPreset::one_shot ||
                        std::find(c.run.arms.begin(), c.run.arms.end(), Arm::spotter_one_shot) != c.run.arms.end();
  if (c.supervisor.kind == SupervisorKind::vlm && one_shot && c.supervisor.examples.empty())
    return fail(errc::invalid_input,
                "the 1-shot context (arm spotter-1shot or episode.context = \"1-shot\") needs supervisor.examples, "
                "an example bank (docs/lessons.md)");
  if (auto ok = policy_preflight(c); !ok) return ok;
  if (auto ok = world_preflight(c); !ok) return ok;
  if (c.supervisor.kind != SupervisorKind::vlm) return ok();
  const auto& v = c.supervisor.vlm;
  auto key = api_key(v);
  if (!key) return unexpected{key.error()};
  // Before any request: the preflight below would already send the key.
  if (auto allowed = refuse_plain_http_key(v, !key->empty(), warnings); !allowed) return allowed;
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor(), vlm_http_options(v));
  // The judge through its API; the screener (the judge's model if none is named) through chat completions.
  const std::string screener_model = v.screener_model.empty() ? v.model : v.screener_model;
  std::vector<std::pair<std::string, bool>> models{{v.model, v.api == JudgeApi::responses}};
  if (v.api == JudgeApi::responses || screener_model != v.model) models.emplace_back(screener_model, false);
  std::string problems;
  for (const auto& url : v.urls)
    for (const auto& [model, responses] : models) {
      transport::HttpRequest request;
      request.url = url + (responses ? "/v1/responses" : "/v1/chat/completions");
      request.headers.emplace_back("content-type", "application/json");
      if (!key->empty()) request.headers.emplace_back("authorization", "Bearer " + *key);
      std::string name;
      append_json_string(name, model);
      request.body =
          responses
              ? fmt::format(R"({{"model":{},"input":"Reply with OK.","max_output_tokens":16}})", name)
              : fmt::format(
                    R"({{"model":{},"messages":[{{"role":"user","content":"Reply with OK."}}],"max_tokens":1}})", name);
      request.timeout = std::chrono::seconds(30);
      auto response = run_to_completion(clock, http.send(request));
      std::string problem;
      if (!response || !*response)
        problem = !response ? response.error().message : (*response).error().message;
      else if ((**response).status < 200 || (**response).status >= 300)
        problem = fmt::format("HTTP {}: {}", (**response).status, vlm::detail::server_message((**response).body));
      if (!problem.empty()) {
        // Never the key, nor credentials or a query in the URL (the transport's message may quote the URL).
        if (!key->empty())
          for (auto at = problem.find(*key); at != std::string::npos; at = problem.find(*key))
            problem.replace(at, key->size(), "***");
        if (const auto at = problem.find(url); at != std::string::npos)
          problem.replace(at, url.size(), transport::redact_url(url));
        problems +=
            fmt::format("\n  {} (model {}): {}", transport::redact_url(url), model, printable_excerpt(problem, 300));
      }
    }
  if (!problems.empty()) return fail(errc::unavailable, "a configured server does not answer:" + problems);
  return ok();
}

}  // namespace spotter::eval
