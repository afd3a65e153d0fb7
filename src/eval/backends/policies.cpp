// policy.kind's factory: the scripted stand-in, and the clients of HTTP + NPZ and openpi policy servers.
#include <fmt/format.h>

#include <type_traits>

#include "../sampling_policy.hpp"
#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/backends/policy/openpi_policy.hpp"
#include "spotter/backends/policy/policy_calls.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/eval/backends.hpp"

namespace spotter::eval {

task<void> PolicyBackend::close() { co_return; }

namespace {

/// Owns an adapter and forwards the Policy concept to it.
template <class P>
class OwnedPolicy final : public PolicyBackend {
 public:
  template <class... Args>
  explicit OwnedPolicy(Args&&... args) : policy_(std::forward<Args>(args)...) {}
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction) override {
    return policy_.infer(observation, instruction);
  }
  bool conditions_on_prefix() const override { return detail::conditions_on_prefix(policy_); }
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix) override {
    return detail::infer_after(policy_, observation, instruction, prefix);
  }
  task<void> close() override {
    if constexpr (requires { policy_.close(); })
      co_await policy_.close();  // openpi: one connection per episode, closed with 1000
    co_return;
  }
  P& get() noexcept { return policy_; }

 private:
  P policy_;
};

/// The cameras a policy server gets, in its order: the config's, or the world's left, right, wrist.
std::vector<std::string> policy_cameras(const PolicySettings& p) {
  if (!p.cameras.empty()) return p.cameras;
  return {sim::TabletopWorld::cameras[0], sim::TabletopWorld::cameras[1], sim::TabletopWorld::cameras[2]};
}

// ---- scripted: the embedded world's stand-in VLA -------------------------------------------------------------

std::unique_ptr<PolicyBackend> scripted_policy(const PolicySettings& p, const PolicyRequest& r) {
  policy::FailureRates rates;
  rates.missed_grasp = p.missed_grasp;
  rates.premature_release = p.premature_release;
  rates.wrong_object = p.wrong_object;
  rates.stops_early = p.stops_early;
  rates.retry_by_chance = p.retry_by_chance;
  auto owned = std::make_unique<OwnedPolicy<policy::ScriptedTabletopPolicy>>(
      r.task, r.truth, r.env_seed + 7, r.preset.horizon_steps, r.preset.chunk_steps, rates);
  owned->get().condition_on_prefix(p.condition_on_prefix);
  return owned;
}

// ---- http-npz: the Cosmos Policy and π0.5 servers of the paper -------------------------------------------------

template <class Clock>
std::unique_ptr<OwnedPolicy<policy::HttpNpzPolicy<Clock>>> http_npz_policy(const PolicySettings& p, Clock& clock,
                                                                           const PolicyRequest& r, const Services& s) {
  const std::vector<std::string> cameras = policy_cameras(p);
  policy::HttpNpzOptions o;
  o.base_url = p.url;
  o.timeout = from_seconds(p.timeout_s);
  o.num_queries = p.num_queries;
  o.seed = r.env_seed;
  o.image_px = p.image_px;
  o.action_dims = p.action_dims;
  o.keep_dims = p.keep_dims;
  o.execute_steps = p.execute_steps.value_or(r.chunk_steps);
  o.primary_camera = cameras.at(0);
  if (cameras.size() > 1) o.secondary_camera = cameras[1];
  if (cameras.size() > 2) o.wrist_camera = cameras[2];
  o.session = r.session;
  o.deflate_request = p.compress;
  o.condition_on_prefix = r.overlap && p.condition_on_prefix;
  auto owned = std::make_unique<OwnedPolicy<policy::HttpNpzPolicy<Clock>>>(*s.http, clock, std::move(o), s.encoder);
  owned->get().observe_attempts(policy::policy_attempts_into(r.trace, clock));
  return owned;
}

// ---- openpi: openpi's serve_policy.py over WebSocket + msgpack --------------------------------------------------

result<std::unique_ptr<OwnedPolicy<policy::OpenpiPolicy>>> openpi_policy(const PolicySettings& p, RealClock& clock,
                                                                         const PolicyRequest& r, const Services& s) {
  auto layout = policy::parse_openpi_layout(p.layout);
  if (!layout) return fail(errc::invalid_input, "policy.layout: " + layout.error().message);
  policy::OpenpiOptions o;
  o.url = p.url;
  o.api_key = s.policy_key;
  o.layout = *layout;
  o.cameras = policy_cameras(p);
  o.image_px = p.image_px;
  o.action_dims = p.action_dims;
  o.keep_dims = p.keep_dims;
  o.execute_steps = p.execute_steps.value_or(r.chunk_steps);
  o.timeout = from_seconds(p.timeout_s);
  o.condition_on_prefix = r.overlap && p.condition_on_prefix;
  auto owned = std::make_unique<OwnedPolicy<policy::OpenpiPolicy>>(clock, std::move(o), s.encoder);
  owned->get().observe_attempts(policy::policy_attempts_into(r.trace, clock));
  return owned;
}

// ---- the experiments' sampler -----------------------------------------------------------------------------------

class NpzSampler final : public SamplingPolicy {
 public:
  explicit NpzSampler(std::unique_ptr<OwnedPolicy<policy::HttpNpzPolicy<RealClock>>> owned)
      : owned_(std::move(owned)) {}
  task<result<Samples>> sample(const Observation& observation, std::string_view instruction, std::uint64_t seed, int k,
                               bool futures) override {
    const policy::NpzSampling sampling{seed, k, futures};
    auto drawn = co_await owned_->get().sample(observation, instruction, sampling);
    if (!drawn) co_return unexpected{drawn.error()};
    Samples out;
    out.chunks = std::move(drawn->chunks);
    for (const std::int64_t s : drawn->seeds) out.seeds.push_back(static_cast<std::uint64_t>(s));
    out.values = std::move(drawn->values);
    out.futures = std::move(drawn->futures);
    out.selected = drawn->selected_index;
    co_return out;
  }
  bool takes_seeds() const override { return true; }
  task<void> close() override { co_await owned_->close(); }

 private:
  std::unique_ptr<OwnedPolicy<policy::HttpNpzPolicy<RealClock>>> owned_;
};

/// openpi's protocol has no seeds and one chunk per observation: k calls, each drawing its own noise.
class RepeatedSampler final : public SamplingPolicy {
 public:
  explicit RepeatedSampler(std::unique_ptr<PolicyBackend> owned) : owned_(std::move(owned)) {}
  task<result<Samples>> sample(const Observation& observation, std::string_view instruction, std::uint64_t seed, int k,
                               bool futures) override {
    (void)futures;
    Samples out;
    for (int i = 0; i < k; ++i) {
      auto chunk = co_await owned_->infer(observation, instruction);
      if (!chunk) co_return unexpected{chunk.error()};
      out.chunks.push_back(std::move(*chunk));
      out.seeds.push_back(seed + static_cast<std::uint64_t>(i));
    }
    co_return out;
  }
  bool takes_seeds() const override { return false; }
  task<void> close() override { co_await owned_->close(); }

 private:
  std::unique_ptr<PolicyBackend> owned_;
};

}  // namespace

template <class Clock>
result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings& settings, Clock& clock,
                                                   const PolicyRequest& request, const Services& services) {
  switch (settings.kind) {
    case PolicyKind::scripted:
      return scripted_policy(settings, request);
    case PolicyKind::http_npz:
    case PolicyKind::openpi:
      if constexpr (std::is_same_v<Clock, RealClock>) {
        if (services.http == nullptr) return fail(errc::invalid_input, "a policy server needs the run's HTTP client");
        if (settings.url.empty())
          return fail(errc::invalid_input,
                      fmt::format("policy.kind = \"{}\" needs policy.url", to_string(settings.kind)));
        if (settings.kind == PolicyKind::http_npz)
          return std::unique_ptr<PolicyBackend>(http_npz_policy(settings, clock, request, services));
        auto openpi = openpi_policy(settings, clock, request, services);
        if (!openpi) return unexpected{openpi.error()};
        return std::unique_ptr<PolicyBackend>(std::move(*openpi));
      } else {
        return fail(errc::invalid_input, fmt::format("policy.kind = \"{}\" runs in real time, not on the virtual clock",
                                                     to_string(settings.kind)));
      }
  }
  return fail(errc::invalid_input, "unknown policy.kind");
}

result<std::unique_ptr<SamplingPolicy>> make_sampling_policy(const PolicySettings& settings, RealClock& clock,
                                                             const PolicyRequest& request, const Services& services) {
  if (settings.kind == PolicyKind::scripted)
    return fail(errc::invalid_input, "the scripted stand-in is copied and reseeded, not sampled");
  if (services.http == nullptr) return fail(errc::invalid_input, "a policy server needs an HTTP client");
  if (settings.url.empty())
    return fail(errc::invalid_input, fmt::format("policy.kind = \"{}\" needs policy.url", to_string(settings.kind)));
  if (settings.kind == PolicyKind::http_npz)
    return std::unique_ptr<SamplingPolicy>(
        std::make_unique<NpzSampler>(http_npz_policy(settings, clock, request, services)));
  auto openpi = openpi_policy(settings, clock, request, services);
  if (!openpi) return unexpected{openpi.error()};
  return std::unique_ptr<SamplingPolicy>(std::make_unique<RepeatedSampler>(std::move(*openpi)));
}

template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, VirtualClock&, const PolicyRequest&,
                                                            const Services&);
template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, RealClock&, const PolicyRequest&,
                                                            const Services&);

latency::Profile make_latency_profile(const LatencySettings& l) {
  latency::Profile p = *latency::profile_named(to_string(l.profile));
  const auto set = [](latency::Model& m, const std::optional<double>& s) {
    if (s) m.mean = from_seconds(*s);
  };
  set(p.inference, l.inference_s);
  set(p.screener, l.screener_s);
  set(p.judge, l.judge_s);
  set(p.review, l.review_s);
  if (l.jitter) p.inference.jitter = p.screener.jitter = p.judge.jitter = p.review.jitter = *l.jitter;
  return p;
}

}  // namespace spotter::eval
