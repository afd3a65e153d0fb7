#pragma once
// The `Policy` adapter of openpi's policy server (`scripts/serve_policy.py`: π0, π0-FAST, π0.5; also the RoboTwin
// servers of the paper): WebSocket + msgpack. On connect the server sends one binary frame of metadata; then each
// observation (a msgpack map, numpy arrays as openpi's msgpack_numpy encodes them: {b"__ndarray__", b"data",
// b"dtype", b"shape"} with bin keys) gets one reply {"actions": [H, D], "server_timing": {"infer_ms"}}. A text
// frame is the server's exception (its traceback, then close 1011). After a dropped connection the client
// reconnects with backoff and sends the current observation again, within the call's deadline. Compiled in
// spotter::policy (msgpack stays out of users' headers); real time only (a network server).
//
// Observation layouts (the key names and shapes of openpi's examples):
//   libero   "observation/image", "observation/wrist_image" uint8 [224,224,3]; "observation/state" float32[8]
//            (eef pos 3, axis-angle 3, gripper qpos 2); "prompt"
//   droid    "observation/exterior_image_1_left", "observation/wrist_image_left" uint8 [224,224,3];
//            "observation/joint_position" float32[7], "observation/gripper_position" float32[1] (0 open .. 1 closed);
//            "prompt"
//   aloha    "images": {"cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"} uint8 [3,224,224] (CHW);
//            "state" float32[14] (per arm: 6 joints, gripper 0..1); "prompt"
//   robotwin "input_rgb_arr": [head, right, left] uint8 [224,224,3]; "input_state" float32[14] (as aloha);
//            "instruction"; "reset" (true on an episode's first call)
// Real-time chunking (spotter's extension, off unless `condition_on_prefix`): a server whose metadata frame holds
// `"rtc_prefix": true` gets an overlapped call's prefix in the observation, as "prev_chunk_left_over" float32
// [rows, D] and "inference_delay" (layout.hpp's PrefixOnWire); a server that does not declare it never sees them.
#include <asio/any_io_executor.hpp>
#include <asio/thread_pool.hpp>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/backends/policy/layout.hpp"
#include "spotter/backends/policy/policy_calls.hpp"
#include "spotter/core/action_chunk.hpp"
#include "spotter/core/observation.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/transport/websocket.hpp"

namespace spotter::policy {

enum class OpenpiLayout { libero, droid, aloha, robotwin };
result<OpenpiLayout> parse_openpi_layout(std::string_view name);
std::string_view to_string(OpenpiLayout layout) noexcept;
/// The image roles of a layout, in order (e.g. libero: "image", "wrist_image").
std::vector<std::string> image_roles(OpenpiLayout layout);

struct OpenpiOptions {
  std::string url = "ws://127.0.0.1:8000";
  std::string api_key;  // sent as "Authorization: Api-Key <key>" when set
  OpenpiLayout layout = OpenpiLayout::libero;
  // Which of the observation's cameras fills each image role of the layout, in image_roles() order; empty: the
  // observation's cameras in their order.
  std::vector<std::string> cameras;
  int image_px = 224;
  int action_dims = 7;                                  // the server's D (LIBERO 7, DROID 8, ALOHA/RoboTwin 14)
  int keep_dims = 7;                                    // leading columns the environment takes
  int execute_steps = 5;                                // of each chunk (openpi's LIBERO client replans every 5 of 10)
  duration timeout = std::chrono::seconds(30);          // one inference: reconnects and resends included
  duration connect_timeout = std::chrono::seconds(10);  // one connection attempt
  duration backoff_initial = std::chrono::milliseconds(250);
  duration backoff_max = std::chrono::seconds(4);
  std::size_t max_message_bytes = 64u << 20;
  bool condition_on_prefix = false;  // send an overlapped call's prefix where the metadata declares "rtc_prefix"
};

/// The msgpack observation of a layout (the bytes the server receives). `first_call` sets RoboTwin's reset.
result<std::string> encode_openpi_observation(const Observation& observation, std::string_view instruction,
                                              const OpenpiOptions& options, bool first_call,
                                              const PrefixOnWire* prefix = nullptr);
/// A reply's actions and server time; shapes, dtype and finiteness checked.
struct OpenpiReply {
  ActionChunk chunk;
  std::optional<duration> server_time;
};
result<OpenpiReply> decode_openpi_reply(std::string_view message, const OpenpiOptions& options);
/// The metadata frame, as a short printable description ("{}" when empty).
result<std::string> describe_openpi_metadata(std::string_view message);
/// Whether the metadata frame is a map with `"rtc_prefix": true`.
bool openpi_declares_rtc_prefix(std::string_view message);

class OpenpiPolicy {
 public:
  /// On `clock`'s io_context. `encoder`: a pool that resizes and packs the images, off the io_context thread
  /// (other lanes' coroutines run there); null: on the calling thread.
  OpenpiPolicy(RealClock& clock, OpenpiOptions options, asio::thread_pool* encoder = nullptr);
  ~OpenpiPolicy();
  OpenpiPolicy(const OpenpiPolicy&) = delete;
  OpenpiPolicy& operator=(const OpenpiPolicy&) = delete;

  /// Connects (if not connected) and reads the metadata frame.
  task<result<void>> connect();
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction);
  /// Policy's optional InfersAfterPrefix: the prefix goes with the observation where the server declared it.
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix);
  /// True once a metadata frame declared the extension, with `condition_on_prefix` on and every column kept.
  bool conditions_on_prefix() const noexcept;
  /// Closes the connection (code 1000).
  task<void> close();

  const std::string& metadata() const noexcept { return metadata_; }
  void observe_attempts(PolicyAttemptObserver observer) { observer_ = std::move(observer); }
  const PolicyCounters& counters() const noexcept { return counters_; }

 private:
  task<result<void>> connect_once(std::chrono::steady_clock::time_point until);
  task<result<ActionChunk>> counted(const Observation& observation, std::string_view instruction,
                                    const ActionPrefix* prefix);
  task<result<ActionChunk>> call(const Observation& observation, std::string_view instruction,
                                 const ActionPrefix* prefix);

  RealClock& clock_;
  asio::any_io_executor executor_;
  OpenpiOptions options_;
  asio::thread_pool* encoder_;
  std::unique_ptr<transport::WebSocket> socket_;
  std::string metadata_;
  bool connected_before_ = false;
  bool first_call_ = true;
  bool declares_prefix_ = false;  // the last metadata frame's "rtc_prefix"
  PolicyCounters counters_;
  PolicyAttemptObserver observer_;
};

}  // namespace spotter::policy
