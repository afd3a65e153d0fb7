#pragma once
// The configuration of an evaluation, from one TOML file that names every part: the world, the policy, the
// supervisor, the paper's preset and its overrides, the latency model on the virtual clock, and the run itself.
// Every key is checked: an unknown key, a wrong type or a value out of range is an error naming the file, the line
// and the key ("configs/x.toml:12: supervisor.api must be "chat" or "responses""). Flags of `spotter run`
// override the file. Compiled in spotter::eval (toml++ stays out of users' headers).
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "spotter/backends/vlm/thinking.hpp"
#include "spotter/core/error.hpp"
#include "spotter/eval/arms.hpp"
#include "spotter/eval/kinds.hpp"
#include "spotter/lessons/exemplar.hpp"
#include "spotter/lessons/lesson.hpp"
#include "spotter/runtime/episode_config.hpp"

namespace spotter::eval {

struct RunSettings {
  std::string set = "builtin:tabletop-full";  // a file of TASK:SEED:EPISODE lines, or builtin:NAME
  std::vector<Arm> arms{Arm::alone_1x, Arm::alone, Arm::spotter};
  int lanes = 2;                 // episodes in flight at once
  std::string out = "out/eval";  // the results directory
  double deadline_s = 0;         // the whole run's (wall) time: then the episodes in flight are cancelled (0: none)
};

struct WorldSettings {
  WorldKind kind = WorldKind::tabletop;  // "tabletop" (the embedded MuJoCo world) or "remote" (a simulator service)
  int image_px = 128;                    // camera images (128 or 256)
  // A simulator service (kind remote, docs/simulator-protocol.md): its protocol port and its oracle port.
  std::string url;         // e.g. "http://127.0.0.1:8100"
  std::string oracle_url;  // e.g. "http://127.0.0.1:8101" (the success predicate; only the harness reads it)
  double timeout_s = 30;   // per request
};

struct PolicySettings {
  PolicyKind kind =
      PolicyKind::scripted;    // "scripted" (the embedded world's stand-in VLA), "http-npz" (the Cosmos Policy and
                               // π0.5 servers of the paper) or "openpi" (openpi's serve_policy.py)
  double missed_grasp = 0.30;  // failure rates of the scripted policy
  double premature_release = 0.06;
  double wrong_object = 0.04;
  double stops_early = 0.10;  // the drawer: stops half-way
  double retry_by_chance = 0.25;
  // A policy server (kinds http-npz and openpi).
  std::string url;                   // http://host:port (http-npz) or ws://host:port (openpi)
  double timeout_s = 30;             // one inference, its retries and reconnects included
  int num_queries = 1;               // http-npz: K candidates, the server selects one by value
  int image_px = 224;                // the server's image size (the world's cameras are resized to it)
  int action_dims = 7;               // the server's D: 7 (Cosmos, LIBERO), 12 (π0.5), 8 (DROID), 14 (ALOHA)
  int keep_dims = 7;                 // leading action columns the world takes (dpos3, drot3, gripper)
  std::optional<int> execute_steps;  // of each chunk; absent: the episode preset's (16 cosmos, 25 pi05)
  std::string layout = "libero";     // openpi: libero, droid, aloha or robotwin
  std::vector<std::string> cameras;  // the world's cameras for the server's images, in the server's order; empty:
                                     // left, right, wrist (http-npz primary, secondary, wrist)
  std::string key_env;               // openpi: an environment variable holding the API key
  bool compress = true;              // http-npz: deflate the request (the protocol's); false: stored, ~10 ms faster
  bool condition_on_prefix = true;   // with episode.overlap: the policy conditions on the frozen prefix (a server:
                                     // where it declares rtc_prefix); false: the episode's seam rule applies
};

struct VlmSettings {
  JudgeApi api = JudgeApi::chat;  // the judge's: "chat" (chat completions: vLLM, llama.cpp, Ollama) or "responses"; the
                                  // screener always speaks chat completions
  std::vector<std::string> urls;  // replica base URLs, e.g. http://127.0.0.1:8000
  std::string model;
  std::string screener_model;                                          // empty: the judge's model
  vlm::ThinkingOff thinking = vlm::ThinkingOff::chat_template_kwargs;  // or reasoning_effort_none, none
  std::string reasoning_effort = "medium";  // the Responses API judge's reasoning effort ("" is not sent)
  std::string key_env;                      // an environment variable holding the API key
  std::string key_file;                     // or a file (its first line)
  double timeout_s = 120;                   // per request
  int max_images = 4;                       // images per prompt the servers take (vLLM's --limit-mm-per-prompt)
  bool stateless = false;                   // Responses API: send the whole conversation every call (no stored state)
  double decision_deadline_s = 300;         // one judge decision or review, retries and re-asks included
  double screening_deadline_s = 60;         // one screening, retries included (then it counts as a flag)
  double stall_s = 60;                      // no byte from a server for this long: the request fails, naming the server
  bool allow_plain_http_key = false;        // an API key over plain http to another machine: refused unless true
};

struct SupervisorSettings {
  SupervisorKind kind = SupervisorKind::heuristic;  // "heuristic" (no network) or "vlm"
  VlmSettings vlm;
  std::string lessons;  // a directory of general lessons for the judge ("" none); read once, frozen for the run
  // The library, read by load_config (parse_config leaves it empty); its digest is part of the config's hash.
  std::shared_ptr<const lessons::Library> library;
  // The no-network judge's choices set whatever the lessons say (JudgeChoices' names, "!NAME" off): the
  // learning mode's trials, or an experiment.
  std::vector<std::string> choices;
  std::string examples;  // the example bank for the 1-shot arm and preset ("" none); read once, frozen
  std::shared_ptr<const std::vector<lessons::Exemplar>> bank;  // read by load_config; its digest is hashed
  std::string bank_digest;
  // Learning only (`spotter learn`'s retries with a VLM judge): per TASK:SEED:EPISODE, what an earlier attempt from
  // the same reset did and how it ended. Never read from a file; an evaluation has none.
  std::shared_ptr<const std::map<std::string, std::string>> earlier_attempts;
};

struct EpisodeSettings {
  ChunkingPreset policy = ChunkingPreset::cosmos;  // "cosmos" (16 of 32, K 4, W 2) or "pi05" (25 of 50, K 2, W 1)
  ContextPreset context = ContextPreset::full_context;
  double budget_factor = 1.8;           // T = factor x the task's step limit
  std::optional<int> lead_limit;        // K; absent: the preset's
  std::optional<int> screening_period;  // W
  std::optional<int> risk_threshold;    // τ
  std::optional<int> max_interventions;
  std::optional<int> max_segments;
  std::optional<int> max_primitives;
  OverlapOptions overlap;        // overlap = true and the overlap_* keys (off: the paper's schedule)
  SupervisionSchedule schedule;  // speculative_judge, screen_while_judging
};

struct LatencySettings {
  LatencyProfileName profile = LatencyProfileName::none;  // "none" or "paper-qwen"; the times below override it
  std::optional<double> inference_s, screener_s, judge_s, review_s;
  std::optional<double> jitter;  // a fraction of the mean
};

struct EvalConfig {
  std::string source;  // the file it came from (for messages)
  RunSettings run;
  WorldSettings world;
  PolicySettings policy;
  SupervisorSettings supervisor;
  EpisodeSettings episode;
  LatencySettings latency;
};

/// Reads and checks a config file.
result<EvalConfig> load_config(const std::string& path);
/// The same from text (`source` names it in messages).
result<EvalConfig> parse_config(std::string_view text, const std::string& source);

/// The effective configuration as TOML (`spotter run --print-config`); parse_config() reads it back unchanged,
/// except that credentials and queries in URLs are shown redacted (never printed).
std::string to_toml(const EvalConfig& config);

/// What a result depends on, as a hash: everything but the run's lanes, output directory and arms (and never an
/// API key). Results written under one hash are refused under another.
std::string config_hash(const EvalConfig& config);
/// The hash of each of the config's sections ("run", "world", "policy", ...), of what the config hash covers: a
/// refused resume names the sections that changed.
std::vector<std::pair<std::string, std::string>> config_section_hashes(const EvalConfig& config);

/// The episode configuration of one task for one arm (presets, overrides, the arm's schedule).
EpisodeConfig episode_config(const EvalConfig& config, Arm arm, const std::string& task_id,
                             const std::string& instruction, int official_steps);

}  // namespace spotter::eval
