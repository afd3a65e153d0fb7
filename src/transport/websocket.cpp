// RFC 6455 client framing on an Asio TCP socket. Every operation runs under a deadline: a steady timer that aborts
// the socket when it fires (the pending read or write then fails and the operation reports a timeout).
#include "spotter/transport/websocket.hpp"

#include <fmt/format.h>
#include <openssl/sha.h>

#include <array>
#include <asio/connect.hpp>
#include <asio/ip/tcp.hpp>
#include <asio/read.hpp>
#include <asio/redirect_error.hpp>
#include <asio/steady_timer.hpp>
#include <asio/use_awaitable.hpp>
#include <asio/write.hpp>
#include <charconv>
#include <functional>
#include <random>

#include "spotter/codec/base64.hpp"
#include "spotter/codec/utf8.hpp"

// g++ 12 reports a false -Wmismatched-new-delete for coroutine frames here (their operator delete against their
// operator new), as in tests/co_test.hpp: a compiler bug, not a mismatch.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

namespace spotter::transport {

result<WsUrl> parse_ws_url(std::string_view url) {
  if (url.starts_with("wss://"))
    return fail(errc::invalid_input, fmt::format("{}: wss:// is not supported (use ws:// to a local TLS proxy)",
                                                 printable_excerpt(url, 200)));
  if (!url.starts_with("ws://"))
    return fail(errc::invalid_input, fmt::format("\"{}\" is not a ws:// URL", printable_excerpt(url, 200)));
  std::string_view rest = url.substr(5);
  WsUrl out;
  const auto slash = rest.find('/');
  std::string_view authority = rest.substr(0, slash);
  if (slash != std::string_view::npos) out.path = std::string(rest.substr(slash));
  if (authority.find('@') != std::string_view::npos)
    return fail(errc::invalid_input, "credentials in a ws:// URL are refused (use the API key setting)");
  if (!authority.empty() && authority.front() == '[') {
    const auto close = authority.find(']');
    if (close == std::string_view::npos) return fail(errc::invalid_input, "an IPv6 host in a ws:// URL lacks its ']'");
    out.host = std::string(authority.substr(1, close - 1));
    authority.remove_prefix(close + 1);
    if (!authority.empty() && authority.front() == ':') out.port = std::string(authority.substr(1));
  } else {
    const auto colon = authority.rfind(':');
    out.host = std::string(authority.substr(0, colon));
    if (colon != std::string_view::npos) out.port = std::string(authority.substr(colon + 1));
  }
  int port = 0;
  const auto [end, ec] = std::from_chars(out.port.data(), out.port.data() + out.port.size(), port);
  if (out.host.empty() || ec != std::errc{} || end != out.port.data() + out.port.size() || port < 1 || port > 65535)
    return fail(errc::invalid_input, fmt::format("\"{}\" has no valid host and port", printable_excerpt(url, 200)));
  return out;
}

std::string websocket_accept(std::string_view key) {
  const std::string input = std::string(key) + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";
  std::array<std::uint8_t, SHA_DIGEST_LENGTH> digest{};
  SHA1(reinterpret_cast<const unsigned char*>(input.data()), input.size(), digest.data());
  return base64(digest);
}

namespace {
enum opcode : std::uint8_t { continuation = 0, text_frame = 1, binary_frame = 2, close_frame = 8, ping = 9, pong = 10 };
}

struct WebSocket::State {
  explicit State(asio::any_io_executor executor) : socket(executor), timer(executor) {}
  asio::ip::tcp::socket socket;
  asio::steady_timer timer;
  std::string inbox;  // bytes read but not consumed
  std::size_t consumed = 0;
  WsOptions options;
  std::mt19937 rng{std::random_device{}()};
  bool close_sent = false;
  bool timed_out = false;
  std::optional<int> close_code;
  std::string peer;  // host:port, for messages
  std::uint64_t operation = 0;
};

namespace {

/// Aborts the socket (and whatever `also` cancels, e.g. a name lookup) when the deadline passes during one
/// operation.
class Watchdog {
 public:
  Watchdog(const std::shared_ptr<WebSocket::State>& s, WebSocket::deadline until, std::function<void()> also = {})
      : state_(s) {
    const std::uint64_t op = ++s->operation;
    s->timed_out = false;
    s->timer.expires_at(until);
    s->timer.async_wait([weak = std::weak_ptr(s), op, also = std::move(also)](const asio::error_code& ec) {
      const auto state = weak.lock();
      if (ec || !state || state->operation != op) return;  // the operation ended: `also` may name a dead object
      state->timed_out = true;
      asio::error_code ignored;
      state->socket.close(ignored);
      if (also) also();
    });
  }
  ~Watchdog() {
    ++state_->operation;  // a handler already queued sees another operation and does nothing
    state_->timer.cancel();
  }
  Watchdog(const Watchdog&) = delete;
  Watchdog& operator=(const Watchdog&) = delete;

 private:
  std::shared_ptr<WebSocket::State> state_;
};

error io_error(const WebSocket::State& s, std::string_view doing, const asio::error_code& ec) {
  if (s.timed_out) return error{errc::timeout, fmt::format("{}: the deadline passed while {}", s.peer, doing)};
  return error{errc::unavailable, fmt::format("{}: {} failed: {}", s.peer, doing, ec.message())};
}

/// Makes `n` unconsumed bytes available in the inbox.
task<result<void>> fill(WebSocket::State& s, std::size_t n, std::string_view doing) {
  while (s.inbox.size() - s.consumed < n) {
    if (s.consumed > 0 && (s.consumed == s.inbox.size() || s.consumed > (1u << 20))) {
      s.inbox.erase(0, s.consumed);  // views from take() are dead by now: callers copy before filling again
      s.consumed = 0;
    }
    const std::size_t old = s.inbox.size();
    const std::size_t want = std::max<std::size_t>(n - (old - s.consumed), 64u << 10);
    s.inbox.resize(old + want);
    asio::error_code ec;
    const std::size_t got = co_await s.socket.async_read_some(asio::buffer(s.inbox.data() + old, want),
                                                              asio::redirect_error(asio::use_awaitable, ec));
    s.inbox.resize(old + got);
    if (ec) co_return unexpected{io_error(s, doing, ec)};
  }
  co_return ok();
}

/// A close frame's payload: the status code, big-endian (no reason text).
std::string close_payload(int code) {
  const char bytes[2] = {static_cast<char>((code >> 8) & 0xff), static_cast<char>(code & 0xff)};
  return std::string(bytes, 2);
}

std::string_view take(WebSocket::State& s, std::size_t n) {
  const std::string_view out(s.inbox.data() + s.consumed, n);
  s.consumed += n;
  return out;
}

/// Appends a data frame's `n` payload bytes to `out`: what the inbox holds, then the rest read straight into `out`.
task<result<void>> read_payload(WebSocket::State& s, std::size_t n, std::string& out) {
  const std::size_t buffered = std::min(n, s.inbox.size() - s.consumed);
  const std::size_t old = out.size();
  if (out.capacity() < old + n)  // doubling, but never past the limit (checked before the frame is read)
    out.reserve(std::min(std::max(old + n, 2 * out.capacity()), std::max(old + n, s.options.max_message_bytes)));
  out.append(take(s, buffered));
  if (buffered == n) co_return ok();
  out.resize(old + n);
  asio::error_code ec;
  co_await asio::async_read(s.socket, asio::buffer(out.data() + old + buffered, n - buffered),
                            asio::redirect_error(asio::use_awaitable, ec));
  if (ec) {
    out.resize(old + buffered);
    co_return unexpected{io_error(s, "reading a frame", ec)};
  }
  co_return ok();
}

task<result<void>> write_frame(WebSocket::State& s, std::uint8_t op, std::string_view payload) {
  std::string frame;
  frame.reserve(payload.size() + 14);
  frame += static_cast<char>(0x80 | op);  // FIN: one frame per message
  const std::size_t n = payload.size();
  if (n < 126) {
    frame += static_cast<char>(0x80 | n);
  } else if (n <= 0xffff) {
    frame += static_cast<char>(0x80 | 126);
    frame += static_cast<char>(n >> 8);
    frame += static_cast<char>(n & 0xff);
  } else {
    frame += static_cast<char>(0x80 | 127);
    for (int i = 7; i >= 0; --i) frame += static_cast<char>((static_cast<std::uint64_t>(n) >> (8 * i)) & 0xff);
  }
  const std::uint32_t key = s.rng();
  std::array<char, 4> mask{};
  for (int i = 0; i < 4; ++i) mask[static_cast<std::size_t>(i)] = static_cast<char>((key >> (8 * i)) & 0xff);
  frame.append(mask.data(), 4);
  const std::size_t body = frame.size();
  frame.append(payload);
  for (std::size_t i = 0; i < n; ++i) frame[body + i] = static_cast<char>(frame[body + i] ^ mask[i % 4]);
  asio::error_code ec;
  co_await asio::async_write(s.socket, asio::buffer(frame), asio::redirect_error(asio::use_awaitable, ec));
  if (ec) co_return unexpected{io_error(s, "sending a frame", ec)};
  co_return ok();
}

}  // namespace

WebSocket::WebSocket(std::shared_ptr<State> state) : state_(std::move(state)) {}
WebSocket::~WebSocket() { abort(); }

bool WebSocket::is_open() const noexcept { return state_->socket.is_open() && !state_->close_code; }
std::optional<int> WebSocket::close_code() const noexcept { return state_->close_code; }
void WebSocket::abort() noexcept {
  asio::error_code ignored;
  state_->socket.close(ignored);
}
bool WebSocket::has_unread_input() const noexcept {
  if (state_->inbox.size() > state_->consumed) return true;
  asio::error_code ec;
  const std::size_t waiting = state_->socket.is_open() ? state_->socket.available(ec) : 0;
  return !ec && waiting > 0;
}

task<result<std::unique_ptr<WebSocket>>> WebSocket::connect(asio::any_io_executor executor, std::string url,
                                                            WsOptions options, deadline until) {
  auto parsed = parse_ws_url(url);
  if (!parsed) co_return unexpected{parsed.error()};
  auto state = std::make_shared<State>(executor);
  state->options = std::move(options);
  state->peer = fmt::format("ws://{}:{}", parsed->host, parsed->port);
  asio::ip::tcp::resolver resolver(executor);
  auto cancel_lookup = [&resolver] { resolver.cancel(); };  // a hanging name lookup ends at the deadline too
  Watchdog watchdog(state, until, cancel_lookup);
  asio::error_code ec;
  const auto endpoints =
      co_await resolver.async_resolve(parsed->host, parsed->port, asio::redirect_error(asio::use_awaitable, ec));
  if (ec) co_return unexpected{io_error(*state, "resolving the host", ec)};
  co_await asio::async_connect(state->socket, endpoints, asio::redirect_error(asio::use_awaitable, ec));
  if (ec) co_return unexpected{io_error(*state, "connecting", ec)};
  state->socket.set_option(asio::ip::tcp::no_delay(true), ec);

  std::array<std::uint8_t, 16> nonce{};
  for (auto& b : nonce) b = static_cast<std::uint8_t>(state->rng());
  const std::string key = base64(nonce);
  std::string request = fmt::format(
      "GET {} HTTP/1.1\r\nHost: {}:{}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: {}\r\n"
      "Sec-WebSocket-Version: 13\r\n",
      parsed->path, parsed->host, parsed->port, key);
  for (const auto& [name, value] : state->options.headers) {
    if (name.find_first_of("\r\n:") != std::string::npos || value.find_first_of("\r\n") != std::string::npos)
      co_return fail(errc::invalid_input,
                     fmt::format("header '{}' holds a line break or colon", printable_excerpt(name, 64)));
    request += name + ": " + value + "\r\n";
  }
  request += "\r\n";
  co_await asio::async_write(state->socket, asio::buffer(request), asio::redirect_error(asio::use_awaitable, ec));
  if (ec) co_return unexpected{io_error(*state, "sending the handshake", ec)};

  // The server's answer, up to the blank line; anything after it is the first frame (openpi's metadata).
  std::size_t head_end = std::string::npos;
  while ((head_end = state->inbox.find("\r\n\r\n")) == std::string::npos) {
    if (state->inbox.size() > 16384)
      co_return fail(errc::invalid_reply, fmt::format("{}: the handshake answer is longer than 16 KB", state->peer));
    if (auto got = co_await fill(*state, state->inbox.size() - state->consumed + 1, "reading the handshake answer");
        !got)
      co_return unexpected{got.error()};
  }
  const std::string head = state->inbox.substr(0, head_end);
  state->consumed = head_end + 4;
  const auto line_end = head.find("\r\n");
  const std::string status_line = head.substr(0, line_end);
  if (status_line.rfind("HTTP/1.1 101", 0) != 0)
    co_return fail(errc::unavailable, fmt::format("{}: the server refused the WebSocket upgrade: \"{}\"", state->peer,
                                                  printable_excerpt(status_line, 120)));
  std::optional<std::string> accept;
  std::size_t at = line_end == std::string::npos ? head.size() : line_end + 2;
  while (at < head.size()) {
    const auto next = std::min(head.find("\r\n", at), head.size());
    const std::string line = head.substr(at, next - at);
    at = next + 2;
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    std::string name = line.substr(0, colon);
    for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    std::string value = line.substr(colon + 1);
    while (!value.empty() && value.front() == ' ') value.erase(0, 1);
    while (!value.empty() && value.back() == ' ') value.pop_back();
    if (name == "sec-websocket-accept") accept = value;
    if (name == "sec-websocket-extensions" && !value.empty())
      co_return fail(errc::invalid_reply,
                     fmt::format("{}: the server chose extensions that were not offered", state->peer));
  }
  if (!accept || *accept != websocket_accept(key))
    co_return fail(errc::invalid_reply, fmt::format("{}: the handshake's Sec-WebSocket-Accept is wrong", state->peer));
  co_return std::unique_ptr<WebSocket>(new WebSocket(std::move(state)));
}

task<result<void>> WebSocket::send(std::string_view payload, deadline until, bool text) {
  const auto state = state_;
  if (!is_open()) co_return fail(errc::unavailable, fmt::format("{}: the connection is closed", state->peer));
  Watchdog watchdog(state, until);
  co_return co_await write_frame(*state, text ? text_frame : binary_frame, payload);
}

task<result<WsMessage>> WebSocket::receive(deadline until) {
  const auto state = state_;
  State& s = *state;
  if (!is_open()) co_return fail(errc::unavailable, fmt::format("{}: the connection is closed", s.peer));
  Watchdog watchdog(state, until);
  WsMessage message;
  bool in_message = false;
  const auto protocol_error = [&](int code, std::string what) -> task<result<WsMessage>> {
    if (!s.close_sent) {
      s.close_sent = true;
      (void)co_await write_frame(s, close_frame, close_payload(code));
    }
    abort();
    co_return fail(errc::invalid_reply, fmt::format("{}: {} (closed with {})", s.peer, what, code));
  };
  for (;;) {
    if (auto got = co_await fill(s, 2, "reading a frame"); !got) co_return unexpected{got.error()};
    const std::string_view head = take(s, 2);
    const auto b0 = static_cast<std::uint8_t>(head[0]), b1 = static_cast<std::uint8_t>(head[1]);
    const bool fin = (b0 & 0x80) != 0;
    const std::uint8_t op = b0 & 0x0f;
    if ((b0 & 0x70) != 0) co_return co_await protocol_error(1002, "a frame has reserved bits set");
    if ((b1 & 0x80) != 0) co_return co_await protocol_error(1002, "the server masked a frame");
    std::uint64_t length = b1 & 0x7f;
    if (length == 126 || length == 127) {
      const std::size_t bytes = length == 126 ? 2 : 8;
      if (auto got = co_await fill(s, bytes, "reading a frame"); !got) co_return unexpected{got.error()};
      const std::string_view ext = take(s, bytes);
      length = 0;
      for (const char c : ext) length = length << 8 | static_cast<std::uint8_t>(c);
      if (bytes == 8 && (length >> 63) != 0)
        co_return co_await protocol_error(1002, "a frame's length has its top bit set");
    }
    const bool control = op >= 8;
    if (control && (length > 125 || !fin))
      co_return co_await protocol_error(1002, "a control frame is too long or fragmented");
    if (op != continuation && op != text_frame && op != binary_frame && op != close_frame && op != ping && op != pong)
      co_return co_await protocol_error(1002, fmt::format("a frame has the reserved opcode {}", op));
    if (!control && message.payload.size() + length > s.options.max_message_bytes)
      co_return co_await protocol_error(1009,
                                        fmt::format("a message is longer than {} bytes", s.options.max_message_bytes));
    if (!control) {
      // Data goes straight into the message, which never grows past the limit: no second copy of a large frame
      // in the inbox, and endless continuation frames are refused when they reach the limit.
      if (op == continuation && !in_message)
        co_return co_await protocol_error(1002, "a continuation frame starts no message");
      if (op != continuation && in_message)
        co_return co_await protocol_error(1002, "a new message began inside a fragmented one");
      if (op != continuation) {
        in_message = true;
        message.text = op == text_frame;
      }
      if (auto got = co_await read_payload(s, static_cast<std::size_t>(length), message.payload); !got)
        co_return unexpected{got.error()};
      if (!fin) continue;
      if (message.text && !valid_utf8(message.payload))
        co_return co_await protocol_error(1007, "a text message is not valid UTF-8");
      co_return message;
    }
    if (auto got = co_await fill(s, static_cast<std::size_t>(length), "reading a frame"); !got)
      co_return unexpected{got.error()};
    const std::string_view payload = take(s, static_cast<std::size_t>(length));
    if (op == ping) {
      if (auto sent = co_await write_frame(s, pong, payload); !sent) co_return unexpected{sent.error()};
      continue;
    }
    if (op == pong) continue;
    if (op == close_frame) {
      int code = 1005;  // no status code present
      std::string reason;
      if (payload.size() == 1) co_return co_await protocol_error(1002, "a close frame has a one-byte payload");
      if (payload.size() >= 2) {
        code = static_cast<std::uint8_t>(payload[0]) << 8 | static_cast<std::uint8_t>(payload[1]);
        reason = printable_excerpt(payload.substr(2), 123);
      }
      s.close_code = code;
      if (!s.close_sent) {
        s.close_sent = true;
        (void)co_await write_frame(s, close_frame, payload.substr(0, std::min<std::size_t>(payload.size(), 2)));
      }
      abort();
      co_return fail(errc::unavailable, fmt::format("{}: the server closed the connection with code {}{}", s.peer, code,
                                                    reason.empty() ? "" : ": " + reason));
    }
    co_return co_await protocol_error(1002, fmt::format("a control frame has the unknown opcode {}", op));
  }
}

task<void> WebSocket::close(int code, deadline until) {
  const auto state = state_;
  if (state->socket.is_open() && !state->close_sent) {
    state->close_sent = true;
    Watchdog watchdog(state, until);
    (void)co_await write_frame(*state, close_frame, close_payload(code));
  }
  abort();
}

}  // namespace spotter::transport
