#pragma once
// The `Policy` adapter of the paper's HTTP + NPZ policy servers (Cosmos Policy, and the authors' π0.5 LeRobot
// server): `GET {base}/health`, `POST {base}/v1/infer` with an NPZ body (media type
// application/vnd.cosmos-policy.rpc+npz, JSON metadata in a uint8 array `__metadata__`, protocol version 2).
// Each call has a fresh request_id and seeds seed..seed+K-1; the server returns K candidates and the one it selected
// by value. A reply is checked as strictly as the reference's own validator before any action reaches the robot
// (kind, version, request_id, selection and time in its metadata; float64 actions and values, int64 seeds, all
// finite), and one that arrives after the call's deadline is never executed. A reply over the 16 MB limit is an
// invalid reply (refused when its Content-Length arrives, not retried). One retry on 429/502/503/504 or a refused
// connection, within the same deadline and with the same request_id (the server treats it as the same request).
// Real-time chunking (spotter's extension, off unless `condition_on_prefix`): a server whose /health JSON declares
// `"rtc_prefix": true` is sent an overlapped call's prefix as the array `prev_chunk_left_over` and the metadata
// field `inference_delay` (layout.hpp's PrefixOnWire); a server that does not declare it never sees them (the
// reference refuses an array it does not know).
#include <fmt/format.h>

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/policy/layout.hpp"
#include "spotter/backends/policy/policy_calls.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/core/task.hpp"
#include "spotter/runtime/offload.hpp"
#include "spotter/transport/http.hpp"
#include "spotter/transport/retry.hpp"
#include "spotter/transport/url.hpp"

namespace spotter::policy {

inline constexpr int npz_protocol_version = 2;
inline constexpr std::string_view npz_media_type = "application/vnd.cosmos-policy.rpc+npz";

struct HttpNpzOptions {
  std::string base_url;                         // e.g. http://127.0.0.1:8777
  duration timeout = std::chrono::seconds(30);  // one inference, its retry included
  int num_queries = 1;                          // K candidates (1..32)
  int denoising_steps = 5;                      // num_denoising_steps_action
  std::uint64_t seed = 0;                       // call n sends seeds seed + n*K .. seed + n*K + K-1
  int image_px = 224;                           // the server's image size
  int action_dims = 7;                          // 7 (Cosmos: dpos3 drot3 gripper) or 12 (π0.5 with base and mode)
  int keep_dims = 7;                            // leading action columns the environment takes
  int execute_steps = 16;                       // of each chunk (Cosmos 16 of 32, π0.5 25 of 50)
  std::string primary_camera = "left";          // -> primary_image
  std::string secondary_camera = "right";       // -> secondary_image
  std::string wrist_camera = "wrist";           // -> wrist_image
  std::string session = "spotter";              // request ids start with it
  bool deflate_request = true;  // the protocol's compressed NPZ; false sends it stored (np.load reads both), which
                                // saves the deflate (~12 ms for three 224 px images here: bench/policy_codec_bench)
  bool condition_on_prefix = false;  // send an overlapped call's prefix where /health declares "rtc_prefix": true
                                     // (asked once, within the first inference's deadline)
};

/// What one request carries (built from an Observation by the client).
struct NpzInferRequest {
  std::string request_id;
  std::string task_description;
  std::uint64_t seed = 0;
  int num_queries = 1;
  int denoising_steps = 5;
  bool return_future_images = false;  // the server imagines each candidate's future frames (Cosmos Policy)
  Image primary, secondary, wrist;
  std::vector<double> proprio;  // robosuite order, 9 values
  std::optional<PrefixOnWire> prefix;
};
result<std::string> encode_infer_request(const NpzInferRequest& request, bool deflate = true);
/// Whether a /health body is a JSON object with `"rtc_prefix": true`.
bool declares_rtc_prefix(std::string_view health_body);

/// A decoded, checked reply: the selected candidate's H x D actions, and every candidate's (the experiments rank
/// them by their values and imagined futures).
struct NpzInferReply {
  Eigen::MatrixXd actions;
  int selected_index = 0;
  std::vector<double> values;
  std::vector<std::int64_t> seeds;
  std::optional<double> elapsed_s;
  std::vector<Eigen::MatrixXd> candidates;  // every candidate's H x D actions, in the server's order
  // With NpzReplyCheck::keep_futures: per candidate, one image per `future_*` array (uint8 [N, H, W, 3]), in the
  // arrays' name order; empty when the reply has none. Empty otherwise: the images are then only counted in the
  // reply's limits, never inflated.
  std::vector<std::vector<Image>> futures;
  std::vector<std::string> future_names;
};
struct NpzReplyCheck {
  std::string request_id;  // the reply's metadata must carry this one
  int num_queries = 1;
  int action_dims = 7;
  std::string server;         // for messages (a redacted URL)
  bool keep_futures = false;  // decode the imagined future images (return_future_images)
};
result<NpzInferReply> decode_infer_reply(std::string_view body, const NpzReplyCheck& check);

/// What one request asks of the server's sampler: seeds seed .. seed + num_queries - 1, and the imagined futures.
struct NpzSampling {
  std::uint64_t seed = 0;
  int num_queries = 1;
  bool futures = false;  // return_future_images, and the reply's future_* images kept
};

/// Every candidate of one reply, as chunks the environment takes, with what the server said of each.
struct NpzSamples {
  std::vector<ActionChunk> chunks;  // in the server's order
  std::vector<std::int64_t> seeds;
  std::vector<double> values;
  std::vector<std::vector<Image>> futures;  // per candidate (empty unless asked for)
  int selected_index = 0;
};

// g++ 12 reports a false -Wmismatched-new-delete for the coroutine frames of this class (their operator delete
// against their operator new), as in tests/co_test.hpp: a compiler bug, not a mismatch.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

template <class Clock>
class HttpNpzPolicy {
 public:
  /// `encoder`: a pool that resizes and compresses the images, off the io_context thread (other lanes' coroutines
  /// run there); null: on the calling thread.
  HttpNpzPolicy(transport::HttpClient& http, Clock& clock, HttpNpzOptions options, asio::thread_pool* encoder = nullptr)
      : http_(http), clock_(clock), options_(std::move(options)), encoder_(encoder), ids_(std::random_device{}()) {
    while (!options_.base_url.empty() && options_.base_url.back() == '/') options_.base_url.pop_back();
  }

  /// GET /health: ok on a 200; a JSON body's `"rtc_prefix": true` declares that the server conditions on a prefix.
  task<result<void>> health() { co_return co_await ask_health(options_.timeout); }

  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction) {
    co_return co_await counted(observation, instruction, nullptr);
  }
  /// Every candidate of one request with the caller's seeds (the experiments' resampling and ranking), under the
  /// same deadline, retry and checks as infer(); a candidate the environment could not take refuses the reply.
  task<result<NpzSamples>> sample(const Observation& observation, std::string_view instruction, NpzSampling sampling) {
    const duration deadline = clock_.now() + options_.timeout;
    ++counters_.calls;
    std::string request_id;
    PolicyAttempt record;
    auto reply = co_await exchange(observation, instruction, nullptr, sampling, deadline, record, request_id);
    if (!reply) {
      ++counters_.failures;
      co_return unexpected{reply.error()};
    }
    NpzSamples out;
    for (const auto& actions : reply->candidates) {
      auto chunk = checked_chunk(actions, options_.action_dims, options_.execute_steps, options_.keep_dims, server());
      if (!chunk) {
        ++counters_.refused;
        ++counters_.failures;
        record.error = chunk.error().message;
        record.server_time.reset();
        report(record);
        co_return unexpected{chunk.error()};
      }
      out.chunks.push_back(std::move(*chunk));
    }
    report(record);
    out.seeds = std::move(reply->seeds);
    out.values = std::move(reply->values);
    out.futures = std::move(reply->futures);
    out.selected_index = reply->selected_index;
    co_return out;
  }
  /// Policy's optional InfersAfterPrefix: the prefix goes with the request where the server declared it.
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix) {
    co_return co_await counted(observation, instruction, conditions_on_prefix() ? &prefix : nullptr);
  }
  /// True once /health declared the extension, with `condition_on_prefix` on and every server column kept.
  bool conditions_on_prefix() const noexcept {
    return options_.condition_on_prefix && declares_prefix_.value_or(false) &&
           options_.keep_dims == options_.action_dims;
  }

  void observe_attempts(PolicyAttemptObserver observer) { observer_ = std::move(observer); }
  const PolicyCounters& counters() const noexcept { return counters_; }
  const HttpNpzOptions& options() const noexcept { return options_; }

 private:
  std::string server() const { return transport::redact_url(options_.base_url); }

  task<result<void>> ask_health(duration timeout) {
    transport::HttpRequest request;
    request.method = "GET";
    request.url = options_.base_url + "/health";
    request.timeout = timeout;
    auto response = co_await http_.send(std::move(request));
    if (!response) co_return unexpected{response.error()};
    if (response->status != 200)
      co_return fail(errc::unavailable, fmt::format("{}/health answered HTTP {}", server(), response->status));
    declares_prefix_ = declares_rtc_prefix(response->body);
    co_return ok();
  }

  task<result<ActionChunk>> counted(const Observation& observation, std::string_view instruction,
                                    const ActionPrefix* prefix) {
    const duration deadline = clock_.now() + options_.timeout;
    if (options_.condition_on_prefix && !declares_prefix_) {
      // Asked once, within this call's deadline: a server that does not answer declares nothing (the inference
      // then says why it failed).
      if (auto answered = co_await ask_health(options_.timeout); !answered) declares_prefix_ = false;
    }
    ++counters_.calls;
    const NpzSampling sampling{options_.seed + inferences_ * static_cast<std::uint64_t>(options_.num_queries),
                               options_.num_queries, false};
    ++inferences_;
    std::string request_id;
    PolicyAttempt record;
    auto reply = co_await exchange(observation, instruction, prefix, sampling, deadline, record, request_id);
    result<ActionChunk> chunk = reply ? checked_chunk(reply->actions, options_.action_dims, options_.execute_steps,
                                                      options_.keep_dims, server())
                                      : result<ActionChunk>(unexpected{reply.error()});
    if (reply && !chunk) {
      ++counters_.refused;
      record.error = chunk.error().message;
      record.server_time.reset();  // a refused reply's time is not reported
    }
    // A server time beyond the round trip is the server's clock or report at fault: reported, never taken as the
    // inference's own time (it would make the client's share negative).
    if (reply && chunk && record.server_time && *record.server_time <= record.round_trip)
      chunk->server_time = record.server_time;
    if (reply) report(record);
    if (!chunk) ++counters_.failures;
    co_return chunk;
  }

  result<std::string> request_body(const Observation& observation, std::string_view instruction,
                                   const ActionPrefix* prefix, const NpzSampling& sampling, std::string& request_id) {
    NpzInferRequest r;
    // Unique across clients and runs (the server answers 409 to an id it saw with another payload); the seeds, not
    // the id, make a call reproducible.
    request_id = fmt::format("{}-{}-{:016x}", options_.session, calls_made_, ids_());
    ++calls_made_;
    r.request_id = request_id;
    r.task_description = std::string(instruction);
    r.seed = sampling.seed;
    r.num_queries = sampling.num_queries;
    r.return_future_images = sampling.futures;
    r.denoising_steps = options_.denoising_steps;
    auto primary = camera_image(observation, options_.primary_camera, options_.image_px);
    auto secondary = camera_image(observation, options_.secondary_camera, options_.image_px);
    auto wrist = camera_image(observation, options_.wrist_camera, options_.image_px);
    auto proprio = robosuite_proprio(observation);
    if (!primary) return unexpected{primary.error()};
    if (!secondary) return unexpected{secondary.error()};
    if (!wrist) return unexpected{wrist.error()};
    if (!proprio) return unexpected{proprio.error()};
    r.primary = *primary;
    r.secondary = *secondary;
    r.wrist = *wrist;
    r.proprio = std::move(*proprio);
    if (prefix != nullptr) {
      auto wire = prefix_on_wire(*prefix, options_.action_dims, server());
      if (!wire) return unexpected{wire.error()};
      r.prefix = std::move(*wire);
    }
    return encode_infer_request(r, options_.deflate_request);
  }

  static transport::RetryOptions retry_rules() {
    transport::RetryOptions o;
    o.max_server_delay = std::chrono::seconds(10);
    o.initial_backoff = std::chrono::milliseconds(200);
    return o;
  }
  static bool retryable(long status) { return status == 429 || status == 502 || status == 503 || status == 504; }

  void report(PolicyAttempt attempt) {
    ++counters_.attempts;
    if (observer_) observer_(attempt);
  }

  /// One request and its attempts: the decoded, checked reply (its last attempt in `record`, for the caller to
  /// complete and report), or why there is none (every attempt reported).
  task<result<NpzInferReply>> exchange(const Observation& observation, std::string_view instruction,
                                       const ActionPrefix* prefix, const NpzSampling& sampling, duration deadline,
                                       PolicyAttempt& record, std::string& request_id) {
    result<std::string> body = fail(errc::adapter_failure, "not encoded");
    if (encoder_ != nullptr)
      body = co_await offload(*encoder_, clock_,
                              [&] { return request_body(observation, instruction, prefix, sampling, request_id); });
    else
      body = request_body(observation, instruction, prefix, sampling, request_id);
    if (!body) co_return unexpected{body.error()};
    for (int attempt = 0;; ++attempt) {
      const bool last = attempt >= 1;
      const duration left = deadline - clock_.now();
      if (left <= duration::zero())
        co_return fail(errc::timeout,
                       fmt::format("{}: the inference's deadline passed before attempt {}", server(), attempt + 1));
      transport::HttpRequest request;
      request.url = options_.base_url + "/v1/infer";
      request.headers.emplace_back("content-type", std::string(npz_media_type));
      request.headers.emplace_back("accept", std::string(npz_media_type));
      request.body = *body;
      request.timeout = left;
      const duration sent = clock_.now();
      auto response = co_await http_.send(std::move(request));
      record = PolicyAttempt{};
      record.url = server() + "/v1/infer";
      record.round_trip = clock_.now() - sent;
      if (!response) {
        record.error = response.error().describe();
        record.retried = !last && response.error().code == errc::unavailable;
        report(record);
        if (record.retried) continue;
        co_return unexpected{response.error()};
      }
      record.status = response->status;
      if (response->status != 200) {
        record.error = fmt::format("HTTP {}: {}", response->status, printable_excerpt(response->body, 200));
        record.retried = !last && retryable(response->status);
        report(record);
        if (record.retried) {
          // The server's retry-after(-ms) up to 10 s, else 200 ms (vlm's rule, with the policy's bounds).
          const duration wait = transport::retry_delay(&*response, 0, retry_rules(), 0.0);
          co_await clock_.sleep_for(std::min(wait, deadline - clock_.now()));
          continue;
        }
        co_return fail(response->status >= 500 || response->status == 429 ? errc::unavailable : errc::invalid_reply,
                       fmt::format("{}/v1/infer answered {}", server(), record.error));
      }
      // Late is never executed: the robot has moved on since the observation this reply answers.
      if (clock_.now() > deadline) {
        ++counters_.refused;
        record.error = "the reply arrived after the call's deadline; not executed";
        report(record);
        co_return fail(errc::timeout, fmt::format("{}: {}", server(), record.error));
      }
      NpzReplyCheck check{request_id, sampling.num_queries, options_.action_dims, server(), sampling.futures};
      auto reply = decode_infer_reply(response->body, check);
      if (!reply) {
        ++counters_.refused;
        record.error = reply.error().message;
        report(record);
        co_return reply;
      }
      if (reply->elapsed_s) record.server_time = from_seconds(*reply->elapsed_s);
      co_return reply;
    }
  }

  transport::HttpClient& http_;
  Clock& clock_;
  HttpNpzOptions options_;
  asio::thread_pool* encoder_;
  std::mt19937_64 ids_;
  std::uint64_t calls_made_ = 0;         // requests made (request ids)
  std::uint64_t inferences_ = 0;         // infer() calls (their seeds)
  std::optional<bool> declares_prefix_;  // unknown until /health answered
  PolicyCounters counters_;
  PolicyAttemptObserver observer_;
};

#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic pop
#endif

}  // namespace spotter::policy
