#pragma once
// Latency wrappers: add a declared service time to any adapter, on the episode's clock. With the virtual
// clock this turns test doubles (or fast real adapters) into a model of deployed ones, so that episode times
// mean what the paper's tables mean; the scheduling code path is the real one.
#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <string_view>

#include "spotter/concepts.hpp"
#include "spotter/runtime/adapters.hpp"

namespace spotter::latency {

/// A service time: mean, with uniform jitter of +- jitter * mean.
struct Model {
  duration mean{};
  double jitter = 0.0;  // fraction of the mean
};

class Sampler {
 public:
  explicit Sampler(std::uint64_t seed) : rng_(seed) {}
  duration sample(const Model& m) {
    if (m.mean <= duration::zero()) return duration::zero();
    const double f = m.jitter > 0 ? std::uniform_real_distribution<double>(1 - m.jitter, 1 + m.jitter)(rng_) : 1.0;
    return duration(static_cast<duration::rep>(static_cast<double>(m.mean.count()) * f));
  }

 private:
  std::mt19937_64 rng_;
};

/// Service times of a deployment, per component.
struct Profile {
  std::string name;
  Model inference;  // policy server, per chunk
  Model screener;   // per window
  Model judge;      // per decision or verification call
  Model review;     // per segment review
};

/// The profile of the paper's Qwen deployment (vLLM, one replica per GPU). The paper gives episode times, not
/// per-call latencies; these are assumptions that reproduce the order of its Table 7 for Cosmos Policy
/// (34 s policy alone and 71 s sync-equivalent on successful episodes): inference 0.9 s per chunk, screening
/// 2.5 s per window of two chunks, a judge decision 20 s, a segment review 10 s, all +-20%.
inline Profile paper_qwen_profile() {
  using std::chrono::milliseconds;
  return {"paper-qwen",
          {milliseconds(900), 0.2},
          {milliseconds(2500), 0.2},
          {milliseconds(20000), 0.2},
          {milliseconds(10000), 0.2}};
}

/// No modelled service time at all (every adapter as fast as the code).
inline Profile no_latency_profile() { return {"none", {}, {}, {}, {}}; }

/// A built-in profile by name: "paper-qwen" or "none".
inline std::optional<Profile> profile_named(std::string_view name) {
  if (name == "paper-qwen") return paper_qwen_profile();
  if (name == "none") return no_latency_profile();
  return std::nullopt;
}

template <class P, class C>
class DelayedPolicy {
 public:
  DelayedPolicy(P& inner, C& clock, Model model, std::uint64_t seed)
      : inner_(inner), clock_(clock), model_(model), sampler_(seed) {}
  // The inner call first, then the service time: a stand-in that reads the world reads it when the
  // request is made, as a server sees the observation it is sent (with overlapped inference the robot moves on
  // meanwhile).
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction) {
    const duration service = sampler_.sample(model_);
    auto chunk = co_await inner_.infer(observation, instruction);
    co_await clock_.sleep_for(service);
    co_return chunk;
  }
  bool conditions_on_prefix() const { return detail::conditions_on_prefix(inner_); }
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix) requires InfersAfterPrefix<P> {
    const duration service = sampler_.sample(model_);
    auto chunk = co_await inner_.infer(observation, instruction, prefix);
    co_await clock_.sleep_for(service);
    co_return chunk;
  }

 private:
  P& inner_;
  C& clock_;
  Model model_;
  Sampler sampler_;
};

template <class S, class C>
class DelayedScreener {
 public:
  DelayedScreener(S& inner, C& clock, Model model, std::uint64_t seed)
      : inner_(inner), clock_(clock), model_(model), sampler_(seed) {}
  task<result<Screening>> screen(const Window& window, const EpisodeView& episode) {
    co_await clock_.sleep_for(sampler_.sample(model_));
    co_return co_await inner_.screen(window, episode);
  }

 private:
  S& inner_;
  C& clock_;
  Model model_;
  Sampler sampler_;
};

template <class J, class C>
class DelayedJudge {
 public:
  DelayedJudge(J& inner, C& clock, Model decide, Model review, std::uint64_t seed)
      : inner_(inner), clock_(clock), decide_(decide), review_(review), sampler_(seed) {}
  task<result<Decision>> decide(const JudgeInput& input) {
    co_await clock_.sleep_for(sampler_.sample(decide_));
    co_return co_await inner_.decide(input);
  }
  task<result<Review>> review(const ReviewInput& input) {
    co_await clock_.sleep_for(sampler_.sample(review_));
    co_return co_await inner_.review(input);
  }

 private:
  J& inner_;
  C& clock_;
  Model decide_;
  Model review_;
  Sampler sampler_;
};

// The wrappers model what they wrap (checked here over the erased adapters of runtime/adapters.hpp).
static_assert(Policy<DelayedPolicy<AnyPolicy, AnyClock>> && Screener<DelayedScreener<AnyScreener, AnyClock>> &&
              Judge<DelayedJudge<AnyJudge, AnyClock>>);

}  // namespace spotter::latency
