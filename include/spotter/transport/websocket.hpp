#pragma once
// A WebSocket client (RFC 6455) on the io_context, for openpi's policy server: the opening handshake with its
// Sec-WebSocket-Accept check, masked client frames, fragmented messages reassembled, pings answered, close codes
// reported, text checked as UTF-8, messages bounded. Hand-written on Asio because no maintained C++ library fits
// here: Debian's websocketpp does not compile as C++20 and libwebsockets runs its own event loop; Debian's libcurl
// has no WebSocket support. SHA-1 for the handshake is OpenSSL's. Plain ws:// only (put a TLS proxy in front of
// a remote server). One operation at a time (openpi's protocol is strictly serial). Compiled in spotter::transport.
#include <asio/any_io_executor.hpp>
#include <chrono>
#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/core/task.hpp"

namespace spotter::transport {

struct WsUrl {
  std::string host;
  std::string port = "80";
  std::string path = "/";
};
/// ws://host[:port][/path]; wss:// and anything else are errors that say so.
result<WsUrl> parse_ws_url(std::string_view url);

/// The Sec-WebSocket-Accept value for a key (RFC 6455 4.2.2): base64(SHA-1(key + GUID)).
std::string websocket_accept(std::string_view key);

struct WsMessage {
  bool text = false;
  std::string payload;
};

struct WsOptions {
  std::vector<std::pair<std::string, std::string>> headers;  // e.g. {"Authorization", "Api-Key ..."}
  std::size_t max_message_bytes = 64u << 20;                 // a larger message closes with 1009
};

class WebSocket {
 public:
  using deadline = std::chrono::steady_clock::time_point;
  struct State;  // the connection (defined in src/transport/websocket.cpp)

  /// Connects and completes the handshake before `until`.
  static task<result<std::unique_ptr<WebSocket>>> connect(asio::any_io_executor executor, std::string url,
                                                          WsOptions options, deadline until);
  ~WebSocket();
  WebSocket(const WebSocket&) = delete;
  WebSocket& operator=(const WebSocket&) = delete;

  /// One whole binary (or text) message, masked, as a single frame.
  task<result<void>> send(std::string_view payload, deadline until, bool text = false);
  /// The next data message; pings are answered and pongs skipped on the way. A close from the server is an
  /// `unavailable` error naming its code and reason (close_code() tells the code).
  task<result<WsMessage>> receive(deadline until);
  /// Sends a close frame (once) and shuts the connection.
  task<void> close(int code = 1000, deadline until = std::chrono::steady_clock::now() + std::chrono::seconds(1));

  bool is_open() const noexcept;
  std::optional<int> close_code() const noexcept;  // the server's, once it closed
  /// Closes the socket at once: a pending operation fails.
  void abort() noexcept;
  /// Bytes arrived that no receive() has read: with a strictly serial protocol, a frame nobody asked for.
  bool has_unread_input() const noexcept;

 private:
  explicit WebSocket(std::shared_ptr<State> state);
  std::shared_ptr<State> state_;
};

}  // namespace spotter::transport
