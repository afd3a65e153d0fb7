#pragma once
// run_episode(): the policy leads, the supervisor runs beside it.
//
//   auto result = spotter::run_to_completion(clock, spotter::run_episode(
//       clock, spotter::Robot{.env = env, .policy = policy},
//       spotter::Supervision{.screener = screener, .judge = judge, .repairer = executor},
//       [&] { return oracle.task_succeeded(); }, config, trace));
//
// Leave out the Supervision for the policy alone. The adapters are checked against their concepts here (a wrong
// one gets a message saying what it misses), erased (runtime/adapters.hpp), and handed to the scheduler, which is
// compiled once in spotter::spotter: two coroutines on the clock's io_context — the policy loop
// (runtime/policy_loop.hpp) and the supervisor (runtime/supervisor.hpp) — over one EpisodeState.
//
// Cancellable (docs/cancellation.md): cancel the coroutine that awaits it — `co_await (run_episode(...) || stop)`
// with asio::experimental::awaitable_operators, a bound cancellation_signal, or run_until() (runtime/run_until.hpp)
// — and the episode stops at its next await, cancels and awaits the supervisor's calls, tells the environment to
// hold (Holds), and returns EndReason::cancelled with its trace closed. At every end the supervisor's calls in
// flight are cancelled and awaited: nothing the episode started outlives it.
#include <concepts>
#include <memory>
#include <utility>

#include "spotter/concepts.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter {

/// The robot side of an episode: all a policy-alone run needs.
template <class E, class P>
struct Robot {
  E& env;     // models Environment
  P& policy;  // models Policy
};

/// The supervision side: the screener, the judge and the executor of its repair plans.
template <class S, class J, class R>
struct Supervision {
  S& screener;  // models Screener
  J& judge;     // models Judge
  R& repairer;  // models RepairExecutor (e.g. spotter::PrimitiveExecutor)
};

namespace runtime {
/// The erased adapters of one episode, owned by the episode's coroutine (so that run_episode() itself is a plain
/// function: no coroutine of the scheduler is instantiated in your translation unit).
class AdapterBundle {
 public:
  virtual ~AdapterBundle() = default;
  virtual Adapters adapters() = 0;
};
/// The scheduler over erased adapters (src/runtime/run_episode.cpp). The adapters the bundle refers to must
/// outlive the task.
task<EpisodeResult> run_erased(std::unique_ptr<AdapterBundle> bundle, EpisodeConfig config, Trace& trace);
}  // namespace runtime

namespace detail {
template <class Done>
constexpr bool termination_predicate() {
  static_assert(std::predicate<Done&>, "spotter: is_done must be callable as bool() (the termination predicate)");
  return true;
}
}  // namespace detail

/// Runs one episode of the policy alone. `is_done` is the caller's termination predicate (a simulator's success
/// oracle, a human's button), checked at every chunk boundary; every span goes into `trace`, and the result's
/// figures are derived from it.
template <class C, class E, class P, class Done>
task<EpisodeResult> run_episode(C& clock, Robot<E, P> robot, Done is_done, EpisodeConfig config, Trace& trace) {
  static_assert(diagnose::clock<C>() && diagnose::environment<E>() && diagnose::policy<P>() &&
                detail::termination_predicate<Done>());
  struct Bundle final : runtime::AdapterBundle {
    Bundle(C& c, Robot<E, P> r, Done d) : clock(c), env(r.env), policy(r.policy), done(std::move(d)) {}
    runtime::Adapters adapters() override { return {clock, env, policy, PredicateRef(done)}; }
    ClockRef<C> clock;
    EnvironmentRef<E> env;
    PolicyRef<P> policy;
    Done done;
  };
  return runtime::run_erased(std::make_unique<Bundle>(clock, robot, std::move(is_done)), std::move(config), trace);
}

/// Runs one supervised episode: as above, with the screener, the judge and the repairs beside the policy. The
/// termination predicate is also checked after every repair step, and never reaches the supervisor.
template <class C, class E, class P, class S, class J, class R, class Done>
task<EpisodeResult> run_episode(C& clock, Robot<E, P> robot, Supervision<S, J, R> supervision, Done is_done,
                                EpisodeConfig config, Trace& trace) {
  static_assert(diagnose::clock<C>() && diagnose::environment<E>() && diagnose::policy<P>() &&
                diagnose::screener<S>() && diagnose::judge<J>() && diagnose::repair_executor<R>() &&
                detail::termination_predicate<Done>());
  struct Bundle final : runtime::AdapterBundle {
    Bundle(C& c, Robot<E, P> r, Supervision<S, J, R> s, Done d)
        : clock(c),
          env(r.env),
          policy(r.policy),
          screener(s.screener),
          judge(s.judge),
          repairer(s.repairer),
          done(std::move(d)) {}
    runtime::Adapters adapters() override {
      return {clock, env, policy, PredicateRef(done), &screener, &judge, &repairer};
    }
    ClockRef<C> clock;
    EnvironmentRef<E> env;
    PolicyRef<P> policy;
    ScreenerRef<S> screener;
    JudgeRef<J> judge;
    RepairExecutorRef<R> repairer;
    Done done;
  };
  return runtime::run_erased(std::make_unique<Bundle>(clock, robot, supervision, std::move(is_done)), std::move(config),
                             trace);
}

}  // namespace spotter
