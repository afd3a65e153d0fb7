// The scheduler, compiled once for every combination of adapters: the policy loop and the supervisor joined
// with && over one EpisodeState (the headers under runtime/ hold each part).
#include "spotter/runtime/run_episode.hpp"

#include <asio/experimental/awaitable_operators.hpp>

#include "spotter/core/trace_summary.hpp"
#include "spotter/runtime/episode_state.hpp"
#include "spotter/runtime/policy_loop.hpp"
#include "spotter/runtime/supervisor.hpp"

namespace spotter::runtime {

task<EpisodeResult> run_erased(std::unique_ptr<AdapterBundle> bundle, EpisodeConfig config, Trace& trace) {
  using namespace asio::experimental::awaitable_operators;
  if (auto valid = validate(config); !valid) {
    EpisodeResult rejected;
    rejected.end_reason = EndReason::invalid_config;
    rejected.end_detail = valid.error_value().message;
    co_return rejected;
  }
  const Adapters adapters = bundle->adapters();
  EpisodeState state(adapters, config, trace);
  if (adapters.supervised())
    co_await (policy_loop(state) && supervisor(state));
  else
    co_await policy_loop(state);
  EpisodeResult result;
  result.end_reason = state.end_reason.value_or(EndReason::budget_spent);
  result.end_detail = std::move(state.end_detail);
  result.steps_used = state.steps_used;
  result.interventions = state.interventions;
  result.unchecked_chunks = std::move(state.unchecked);
  result.summary = summarize(trace);
  co_return result;
}

}  // namespace spotter::runtime
