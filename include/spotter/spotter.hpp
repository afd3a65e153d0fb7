#pragma once
// The core of spotter — what running an episode over your own adapters needs: the concepts, the value types, the
// clocks, the configuration and run_episode(). Kept light on purpose (it is in every translation unit of a robot
// stack that uses spotter); include what you use beyond it: spotter/codec/trace_jsonl.hpp (writing a trace),
// spotter/runtime/offload.hpp (a thread pool for CPU-heavy adapter work), spotter/primitives/* (the repair plan
// language and its executor), spotter/rules/* (the decision rules as pure functions).
#include "spotter/concepts.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/core/trace_summary.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/runtime/run_until.hpp"
#include "spotter/version.hpp"
