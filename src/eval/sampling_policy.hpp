#pragma once
// A policy server as the experiments ask it (internal to spotter::eval): K candidates from one observation, drawn
// with the seeds the harness picks, and what the server says of each. Built by policies.cpp's factory, from the
// same settings as the evaluation's client.
#include <cstdint>
#include <memory>
#include <string_view>
#include <vector>

#include "spotter/core/action_chunk.hpp"
#include "spotter/core/image.hpp"
#include "spotter/core/observation.hpp"
#include "spotter/eval/backends.hpp"

namespace spotter::eval {

struct Samples {
  std::vector<ActionChunk> chunks;
  std::vector<std::uint64_t> seeds;         // each candidate's (openpi: the harness's label; the server draws)
  std::vector<double> values;               // per candidate, where the server returns them (empty: none)
  std::vector<std::vector<Image>> futures;  // per candidate, where it imagines them (empty: none)
  int selected = 0;                         // the one the server selected (its best value; 0 without values)
};

class SamplingPolicy {
 public:
  virtual ~SamplingPolicy() = default;
  /// `k` candidates from one observation: seeds `seed` .. `seed` + k - 1 where the server takes seeds (HTTP +
  /// NPZ: one request with num_queries = k), else k calls; `futures` asks for the imagined frames.
  virtual task<result<Samples>> sample(const Observation& observation, std::string_view instruction, std::uint64_t seed,
                                       int k, bool futures) = 0;
  /// Whether the server draws with the seeds it is sent (openpi's protocol carries none).
  virtual bool takes_seeds() const = 0;
  virtual task<void> close() = 0;
};

/// policy.kind http-npz or openpi, on `clock`'s io_context and `services.http`; the scripted stand-in is an error
/// (the experiments copy and reseed it instead).
result<std::unique_ptr<SamplingPolicy>> make_sampling_policy(const PolicySettings& settings, RealClock& clock,
                                                             const PolicyRequest& request, const Services& services);

}  // namespace spotter::eval
