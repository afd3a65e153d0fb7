#pragma once
// One factory per kind of world, policy and supervisor, and the latency model: each builds an owning, type-erased
// adapter from its config section, for one episode. The evaluation and example 04 build their parts here. Adding
// a backend: its adapter, an enumerator in eval/kinds.hpp and one case in its factory (docs/adding-a-backend.md).
// Compiled in spotter::eval for spotter's two clocks.
#include <Eigen/Geometry>
#include <asio/thread_pool.hpp>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "spotter/backends/latency/latency.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/primitives/executor.hpp"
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

/// What an episode reads of its world besides the environment: the harness's success predicate, the scripted
/// stand-in's privileged reads, where repairs may move and the cameras a VLM judge is told it sees.
struct WorldHooks {
  policy::ScriptedTabletopPolicy::TruthSource policy_truth;    // what the scripted stand-in reads each chunk
  policy::ScriptedTabletopPolicy::TruthSource detector_truth;  // what the oracle-retry arm's detector reads
  std::function<bool()> succeeded;                             // the termination predicate, between steps
  std::function<task<result<bool>>()> final_success;           // the score, once the episode has ended
  ExecutorLimits limits;                                       // where repairs may move, the empty-grasp threshold
  std::vector<CameraInfo> cameras;                             // what a VLM judge is told it sees
};

/// A world the factory opened for one episode, owned by the episode: the environment the robot and the repairs
/// drive, its task and hooks. close() ends it (the service's session; the embedded world on its physics thread)
/// and must be awaited before it is destroyed.
class WorldBackend {
 public:
  WorldBackend() = default;
  WorldBackend(const WorldBackend&) = delete;  // its parts refer to each other
  WorldBackend& operator=(const WorldBackend&) = delete;
  virtual ~WorldBackend() = default;
  virtual AnyCartesianEnvironment& env() = 0;
  virtual MontageLayout vlm_layout() = 0;  // the montage a VLM reads on this world
  virtual task<void> close() = 0;
  /// Calls `frame` with the left camera's image after every `every_steps`-th step, on the world's thread (a
  /// world that cannot: an error saying so).
  virtual result<void> film(std::function<void(const Image&)> frame, int every_steps) {
    (void)frame;
    (void)every_steps;
    return fail(errc::invalid_input, "videos need the embedded world (world.kind = \"tabletop\")");
  }

  sim::TaskSpec spec;          // the task as this world runs it
  std::uint64_t env_seed = 0;  // the scene's seed, from the episode's seed and index
  WorldHooks hooks;
};

/// The episode a world is opened for.
struct WorldRequest {
  std::string task;
  std::uint64_t seed = 0;
  std::uint64_t episode = 0;
  bool cameras = false;                  // rendered and recorded in every chunk (a supervisor or a policy server)
  asio::thread_pool* physics = nullptr;  // the embedded world's thread (world.kind = "tabletop")
};

/// world.kind: tabletop (the embedded MuJoCo world on `request.physics`, any clock) or remote (a simulator
/// service at world.url, its oracle at world.oracle_url; on the run's HTTP client, or the episode's own on the
/// virtual clock). A service that cannot be reached, or lacks the task, is an error.
template <class Clock>
task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings& settings, Clock& clock,
                                                       WorldRequest request, const Services& services);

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
  bool overlap =
      false;  // overlapped inference: a server that declares RTC is sent the prefix (policy.condition_on_prefix)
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
  MontageLayout layout;                             // the montage a VLM reads on this world
  std::vector<CameraInfo> cameras;                  // what a VLM judge is told it sees
  std::optional<Eigen::AlignedBox3d> workspace;     // where repairs may move [m]; none: not checked
  Trace& trace;                                     // VLM servers' HTTP attempts go here
  std::string instruction;                          // the episode's (a VLM judge's briefing lists its lessons' titles)
  std::shared_ptr<const lessons::Library> lessons;  // the judge's general lessons (none: no lessons)
  std::vector<std::string> choices;                 // supervisor.choices
  std::shared_ptr<const lessons::Exemplar> exemplar;  // the 1-shot example for this episode (none: zero-shot)
  std::string earlier_attempt;  // learning only: what an earlier attempt at this episode did (a VLM judge's briefing)
};

/// supervisor.kind: heuristic (the no-network screener and judge, any clock); vlm with supervisor.api chat or
/// responses (real time: an error on the virtual clock).
template <class Clock>
result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings& settings, Clock& clock,
                                                           const SupervisorRequest& request, const Services& services);

/// latency.profile with its overrides.
latency::Profile make_latency_profile(const LatencySettings& settings);

extern template task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings&, VirtualClock&,
                                                                       WorldRequest, const Services&);
extern template task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings&, RealClock&, WorldRequest,
                                                                       const Services&);
extern template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, VirtualClock&,
                                                                   const PolicyRequest&, const Services&);
extern template result<std::unique_ptr<PolicyBackend>> make_policy(const PolicySettings&, RealClock&,
                                                                   const PolicyRequest&, const Services&);
extern template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, VirtualClock&,
                                                                           const SupervisorRequest&, const Services&);
extern template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, RealClock&,
                                                                           const SupervisorRequest&, const Services&);

}  // namespace spotter::eval
