#pragma once
// One factory per kind of policy and supervisor, and the latency model: each builds an owning, type-erased adapter
// from its config section, for one episode. The evaluation and example 04 build their parts here (a world is
// chosen by WorldKind in src/eval/episode.cpp). Adding a backend: its adapter, an enumerator in eval/kinds.hpp and
// one case in its factory (docs/adding-a-backend.md). Compiled in spotter::eval for spotter's two clocks.
#include <Eigen/Geometry>
#include <asio/thread_pool.hpp>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "spotter/backends/latency/latency.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/primitives/plan_rules.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/transport/http.hpp"

namespace spotter::vlm {
class ReplicaPool;
}

namespace spotter::eval {

/// What the backends of a run in real time share between its episodes (null and empty on a virtual clock).
struct Services {
  transport::HttpClient* http = nullptr;  // one client for every server
  vlm::ReplicaPool* replicas = nullptr;   // the VLM servers (supervisor.kind = "vlm")
  asio::thread_pool* encoder = nullptr;   // images encoded off the io_context thread
  std::string vlm_key;                    // never logged
  std::string policy_key;                 // openpi's, if any
};

/// A policy the factory built, owned by the episode; close() ends what it holds open (openpi's connection).
class PolicyBackend : public AnyPolicy {
 public:
  virtual task<void> close();
};

/// The episode a policy is built for.
struct PolicyRequest {
  const sim::TaskSpec& task;
  std::uint64_t env_seed = 0;
  std::string session;                                // names the episode to a server
  PolicyPreset preset;                                // horizon and executed steps
  int chunk_steps = 0;                                // executed per chunk in this episode
  policy::ScriptedTabletopPolicy::TruthSource truth;  // the scripted stand-in's privileged reads
  Trace& trace;                                       // a server's HTTP attempts go here
};

/// policy.kind: scripted (any clock), http-npz and openpi (real time: an error on the virtual clock).
template <class Clock>
result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings& settings, Clock& clock,
                                                   const PolicyRequest& request, const Services& services);

/// A screener and a judge the factory built, owned by the episode.
class SupervisorBackend {
 public:
  SupervisorBackend() = default;
  SupervisorBackend(const SupervisorBackend&) = delete;  // its parts refer to each other
  SupervisorBackend& operator=(const SupervisorBackend&) = delete;
  virtual ~SupervisorBackend() = default;
  virtual AnyScreener& screener() = 0;
  virtual AnyJudge& judge() = 0;
};

/// The episode a supervisor is built for: what its world shows a VLM and where repairs may move.
struct SupervisorRequest {
  std::uint64_t env_seed = 0;
  std::string session;  // routes a judge's conversation to one replica
  ContextLimits context;
  MontageLayout layout;                          // the montage a VLM reads on this world
  std::vector<CameraInfo> cameras;               // what a VLM judge is told it sees
  std::optional<Eigen::AlignedBox3d> workspace;  // where repairs may move [m]; none: not checked
  Trace& trace;                                  // VLM servers' HTTP attempts go here
};

/// supervisor.kind: heuristic (the no-network screener and judge, any clock); vlm with supervisor.api chat or
/// responses (real time: an error on the virtual clock).
template <class Clock>
result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings& settings, Clock& clock,
                                                           const SupervisorRequest& request, const Services& services);

/// latency.profile with its overrides.
latency::Profile make_latency_profile(const LatencySettings& settings);

extern template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, VirtualClock&,
                                                                   const PolicyRequest&, const Services&);
extern template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, RealClock&,
                                                                   const PolicyRequest&, const Services&);
extern template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, VirtualClock&,
                                                                           const SupervisorRequest&, const Services&);
extern template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, RealClock&,
                                                                           const SupervisorRequest&, const Services&);

}  // namespace spotter::eval
