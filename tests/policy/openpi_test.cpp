// The WebSocket framing against a raw loopback peer that writes the bytes of each case (autobahn-style: fragments,
// pings, reserved bits, masks, opcodes, UTF-8, sizes, close codes), and the openpi client against a fixture server
// built from websockets and msgpack as openpi's own server is.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <asio/experimental/awaitable_operators.hpp>
#include <asio/steady_timer.hpp>
#include <catch2/catch.hpp>
#include <cstdio>
#include <thread>

#include "co_test.hpp"
#include "policy/constant_image.hpp"
#include "policy/peak_memory.hpp"
#include "policy/python_server.hpp"
#include "spotter/backends/policy/openpi_policy.hpp"
#include "spotter/codec/npz.hpp"

using namespace spotter;
using namespace spotter::policy;
using namespace spotter::npz;
using namespace spotter::transport;

namespace {

// ---- a raw WebSocket peer ----------------------------------------------------------------------------------

std::string frame(std::uint8_t first_byte, std::string_view payload, bool masked = false) {
  std::string f(1, static_cast<char>(first_byte));
  const std::uint8_t mask_bit = masked ? 0x80 : 0;
  if (payload.size() < 126) {
    f += static_cast<char>(mask_bit | payload.size());
  } else if (payload.size() <= 0xffff) {
    f += static_cast<char>(mask_bit | 126);
    f += static_cast<char>(payload.size() >> 8);
    f += static_cast<char>(payload.size() & 0xff);
  } else {
    f += static_cast<char>(mask_bit | 127);
    for (int i = 7; i >= 0; --i) f += static_cast<char>((static_cast<std::uint64_t>(payload.size()) >> (8 * i)) & 0xff);
  }
  if (masked) f += std::string(4, '\0');  // a zero mask: the payload as is
  return f + std::string(payload);
}

struct ClientFrame {
  std::uint8_t opcode = 0;
  bool masked = false;
  std::string payload;
};

/// One connection of a peer that completes the handshake and then runs the case's script on the socket.
class RawPeer {
 public:
  using Script = std::function<void(RawPeer&)>;
  explicit RawPeer(Script script, bool wrong_accept = false) {
    listener_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(listener_, reinterpret_cast<sockaddr*>(&address), sizeof address);
    ::listen(listener_, 1);
    socklen_t length = sizeof address;
    ::getsockname(listener_, reinterpret_cast<sockaddr*>(&address), &length);
    port_ = ntohs(address.sin_port);
    thread_ = std::thread([this, script = std::move(script), wrong_accept] {
      fd_ = ::accept(listener_, nullptr, nullptr);
      std::string request;
      char c = 0;
      while (request.find("\r\n\r\n") == std::string::npos && ::read(fd_, &c, 1) == 1) request += c;
      const auto at = request.find("Sec-WebSocket-Key: ") + 19;
      const std::string key = request.substr(at, request.find("\r\n", at) - at);
      write("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: " +
            (wrong_accept ? std::string("bm90IHRoZSByaWdodCBvbmU=") : websocket_accept(key)) + "\r\n\r\n");
      script(*this);
      ::shutdown(fd_, SHUT_RDWR);
      ::close(fd_);
    });
  }
  ~RawPeer() {
    thread_.join();
    ::close(listener_);
  }
  std::string url() const { return "ws://127.0.0.1:" + std::to_string(port_) + "/"; }

  void write(std::string_view bytes) {
    while (!bytes.empty()) {
      const auto n = ::send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL);
      if (n <= 0) return;
      bytes.remove_prefix(static_cast<std::size_t>(n));
    }
  }
  /// The client's next frame, unmasked ({} at end of stream).
  ClientFrame read_frame() {
    ClientFrame f;
    std::uint8_t head[2];
    if (!read_exact(head, 2)) return f;
    f.opcode = head[0] & 0x0f;
    f.masked = (head[1] & 0x80) != 0;
    std::uint64_t n = head[1] & 0x7f;
    if (n >= 126) {
      std::uint8_t ext[8];
      const int bytes = n == 126 ? 2 : 8;
      read_exact(ext, bytes);
      n = 0;
      for (int i = 0; i < bytes; ++i) n = n << 8 | ext[i];
    }
    std::uint8_t mask[4] = {0, 0, 0, 0};
    if (f.masked) read_exact(mask, 4);
    f.payload.resize(n);
    read_exact(reinterpret_cast<std::uint8_t*>(f.payload.data()), n);
    for (std::size_t i = 0; i < n; ++i) f.payload[i] = static_cast<char>(f.payload[i] ^ mask[i % 4]);
    return f;
  }
  static int close_code(const ClientFrame& f) {
    return f.payload.size() >= 2
               ? static_cast<std::uint8_t>(f.payload[0]) << 8 | static_cast<std::uint8_t>(f.payload[1])
               : -1;
  }

 private:
  bool read_exact(std::uint8_t* out, std::size_t n) {
    std::size_t got = 0;
    while (got < n) {
      const auto r = ::read(fd_, out + got, n - got);
      if (r <= 0) return false;
      got += static_cast<std::size_t>(r);
    }
    return true;
  }
  int listener_ = -1;
  int fd_ = -1;
  int port_ = 0;
  std::thread thread_;
};

auto soon() { return std::chrono::steady_clock::now() + std::chrono::seconds(10); }

// ---- observations ------------------------------------------------------------------------------------------

using test::constant_image;

Observation observation(int arms, int joints) {
  Observation o;
  const char* cameras[] = {"left", "right", "wrist", "wrist_right"};
  for (int i = 0; i < 4; ++i)
    o.images.push_back({cameras[i], constant_image(128, static_cast<std::uint8_t>(51 * (i + 1)))});
  for (int a = 0; a < arms; ++a) {
    ArmState arm;
    arm.ee_pose.translation() = Eigen::Vector3d(0.25 + a, -0.1, 0.3);
    arm.aperture_mm = 40;
    arm.joints = Eigen::VectorXd::LinSpaced(joints, 0.5 + a, 1.5 + a);
    o.arms.push_back(arm);
  }
  return o;
}

test::PythonServer& openpi_server() {
  static test::PythonServer s("openpi_server.py");
  return s;
}

OpenpiOptions openpi(const std::string& path, OpenpiLayout layout = OpenpiLayout::libero) {
  OpenpiOptions o;
  o.url = openpi_server().ws(path);
  o.layout = layout;
  o.timeout = std::chrono::seconds(10);
  o.backoff_initial = std::chrono::milliseconds(20);
  return o;
}

}  // namespace

CO_TEST_CASE("websocket: fragments are reassembled, pings answered with masked pongs, long lengths read",
             "[policy][websocket]") {
  const std::string big(70000, 'x'), medium(300, 'y');
  int pong_code = -1;
  bool pong_masked = false;
  std::string pong_payload, client_payload;
  bool client_masked = false;
  {
    RawPeer peer([&](RawPeer& p) {
      p.write(frame(0x02, "hel") + frame(0x89, "ping!") + frame(0x00, "lo ") + frame(0x80, "world"));
      const ClientFrame pong = p.read_frame();
      pong_code = pong.opcode;
      pong_masked = pong.masked;
      pong_payload = pong.payload;
      p.write(frame(0x82, big) + frame(0x81, medium) + frame(0x8a, "unsolicited pong") + frame(0x82, ""));
      const ClientFrame sent = p.read_frame();
      client_masked = sent.masked;
      client_payload = sent.payload;
    });
    auto ws = co_await WebSocket::connect(co.context.get_executor(), peer.url(), {}, soon());
    REQUIRE(ws.has_value());
    auto first = co_await (*ws)->receive(soon());
    REQUIRE(first.has_value());
    CHECK_FALSE(first->text);
    CHECK(first->payload == "hello world");
    auto second = co_await (*ws)->receive(soon());
    REQUIRE(second.has_value());
    CHECK(second->payload == big);  // 64-bit length
    auto third = co_await (*ws)->receive(soon());
    REQUIRE(third.has_value());
    CHECK(third->text);
    CHECK(third->payload == medium);               // 16-bit length
    auto empty = co_await (*ws)->receive(soon());  // the unsolicited pong is skipped
    REQUIRE(empty.has_value());
    CHECK(empty->payload.empty());
    REQUIRE((co_await (*ws)->send("from the client", soon())).has_value());
    co_await (*ws)->close();
  }
  CHECK(pong_code == 0x0a);
  CHECK(pong_masked);
  CHECK(pong_payload == "ping!");
  CHECK(client_masked);
  CHECK(client_payload == "from the client");
}

CO_TEST_CASE("websocket: protocol violations close with 1002, 1007 or 1009 and name the fault", "[policy][websocket]") {
  struct Case {
    std::string bytes;
    int code;
    std::string words;
    std::size_t max_message = 64u << 20;
  };
  std::vector<Case> cases;
  cases.push_back({frame(0xc2, "x"), 1002, "reserved bits"});
  cases.push_back({frame(0x82, "x", true), 1002, "masked a frame"});
  cases.push_back({frame(0x83, "x"), 1002, "reserved opcode 3"});
  cases.push_back({frame(0x09, "p"), 1002, "control frame is too long or fragmented"});
  cases.push_back({frame(0x80, "x"), 1002, "continuation frame starts no message"});
  cases.push_back({frame(0x02, "a") + frame(0x82, "b"), 1002, "new message began inside a fragmented one"});
  cases.push_back({frame(0x81, "\xff\xfe"), 1007, "not valid UTF-8"});
  cases.push_back({frame(0x82, std::string(2000, 'z')), 1009, "longer than 1000 bytes", 1000});
  for (const auto& c : cases) {
    CAPTURE(c.words);
    int code = -1;
    {
      RawPeer peer([&](RawPeer& p) {
        p.write(c.bytes);
        code = RawPeer::close_code(p.read_frame());
      });
      WsOptions options;
      options.max_message_bytes = c.max_message;
      auto ws = co_await WebSocket::connect(co.context.get_executor(), peer.url(), options, soon());
      REQUIRE(ws.has_value());
      auto message = co_await (*ws)->receive(soon());
      REQUIRE_FALSE(message.has_value());
      CHECK(message.error().code == errc::invalid_reply);
      CHECK_THAT(message.error().message, Catch::Contains(c.words));
      CHECK_FALSE((*ws)->is_open());
    }
    CHECK(code == c.code);
  }
}

CO_TEST_CASE("websocket: a server's close code and reason are reported and echoed and a wrong accept is refused",
             "[policy][websocket]") {
  int echoed = -1;
  {
    RawPeer peer([&](RawPeer& p) {
      p.write(frame(0x88, std::string("\x03\xf3", 2) + "Internal server error"));
      echoed = RawPeer::close_code(p.read_frame());
    });
    auto ws = co_await WebSocket::connect(co.context.get_executor(), peer.url(), {}, soon());
    REQUIRE(ws.has_value());
    auto message = co_await (*ws)->receive(soon());
    REQUIRE_FALSE(message.has_value());
    CHECK(message.error().code == errc::unavailable);
    CHECK_THAT(message.error().message, Catch::Contains("code 1011: Internal server error"));
    CHECK((*ws)->close_code() == 1011);
  }
  CHECK(echoed == 1011);
  {
    RawPeer peer([](RawPeer&) {}, /*wrong_accept=*/true);
    auto ws = co_await WebSocket::connect(co.context.get_executor(), peer.url(), {}, soon());
    REQUIRE_FALSE(ws.has_value());
    CHECK_THAT(ws.error().message, Catch::Contains("Sec-WebSocket-Accept is wrong"));
  }
  for (const char* bad :
       {"wss://example.com/", "http://127.0.0.1:1/", "ws://:80/", "ws://host:99999/", "ws://u:p@h/"}) {
    CAPTURE(bad);
    CHECK_FALSE(parse_ws_url(bad).has_value());
  }
  auto v6 = parse_ws_url("ws://[::1]:8000/policy");
  REQUIRE(v6.has_value());
  CHECK(v6->host == "::1");
  CHECK(v6->port == "8000");
  CHECK(v6->path == "/policy");
  // RFC 6455's own example of the accept value.
  CHECK(websocket_accept("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
}

CO_TEST_CASE("openpi: every layout round trips through the fixture server with its keys, dtypes and shapes",
             "[policy][openpi]") {
  struct Case {
    OpenpiLayout layout;
    int arms, joints, dims;
    std::vector<std::string> cameras;
    double first_image_mean, state0;
  };
  const std::vector<Case> cases{
      {OpenpiLayout::libero, 1, 7, 7, {"left", "wrist"}, 0.2, 0.25},  // state[0]: eef x
      {OpenpiLayout::droid, 1, 7, 8, {"right", "wrist"}, 0.4, 0.5},   // state[0]: joint 0
      {OpenpiLayout::aloha, 2, 6, 14, {"left", "right", "wrist", "wrist_right"}, 0.2, 0.5},
      {OpenpiLayout::robotwin, 2, 7, 14, {"wrist", "right", "left"}, 0.6, 0.5},
  };
  asio::thread_pool encoder(1);
  for (const auto& c : cases) {
    CAPTURE(to_string(c.layout));
    OpenpiOptions o = openpi("/" + std::string(to_string(c.layout)) + "/ok", c.layout);
    o.cameras = c.cameras;
    o.action_dims = c.dims;
    o.keep_dims = 7;
    OpenpiPolicy policy(co.clock, o, &encoder);  // observations packed on the pool, as the evaluation does
    std::vector<PolicyAttempt> attempts;
    policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
    const Observation obs = observation(c.arms, c.joints);
    for (int call = 1; call <= 2; ++call) {
      auto chunk = co_await policy.infer(obs, "put the bowl on the plate");
      REQUIRE(chunk.has_value());
      REQUIRE(chunk->horizon() == 10);
      CHECK(chunk->actions.cols() == 7);
      CHECK(chunk->execute_steps == 5);
      CHECK(chunk->actions(0, 0) == Approx(c.first_image_mean).epsilon(1e-6));
      CHECK(chunk->actions(0, 1) == Approx(c.state0).epsilon(1e-6));
      CHECK(chunk->actions(0, 2) == 25);                                                         // the prompt's length
      CHECK(chunk->actions(0, 3) == (c.layout == OpenpiLayout::robotwin && call == 1 ? 1 : 0));  // reset
      CHECK(chunk->actions(0, 4) == call);  // one connection, serial calls
      CHECK(chunk->actions(2, 3) == Approx(0.02 + 0.003));
      REQUIRE(chunk->server_time.has_value());
      CHECK(to_seconds(*chunk->server_time) == Approx(0.01725));
    }
    CHECK_THAT(policy.metadata(), Catch::Contains("spotter openpi fixture"));
    REQUIRE(attempts.size() == 2);
    CHECK(attempts[1].error.empty());
    CHECK(policy.counters().reconnects == 0);
    co_await policy.close();
  }
}

CO_TEST_CASE("openpi: what a layout needs from the observation is checked before anything is sent",
             "[policy][openpi]") {
  OpenpiOptions o;
  o.layout = OpenpiLayout::droid;
  auto droid = encode_openpi_observation(observation(1, 6), "x", o, true);
  REQUIRE_FALSE(droid.has_value());
  CHECK_THAT(droid.error().message, Catch::Contains("needs 7 joint positions; the arm reports 6"));
  o.layout = OpenpiLayout::aloha;
  auto aloha = encode_openpi_observation(observation(1, 6), "x", o, true);
  REQUIRE_FALSE(aloha.has_value());
  CHECK_THAT(aloha.error().message, Catch::Contains("needs two arms; the observation has 1"));
  o.layout = OpenpiLayout::libero;
  o.cameras = {"left", "gripper"};
  auto libero = encode_openpi_observation(observation(1, 7), "x", o, true);
  REQUIRE_FALSE(libero.has_value());
  CHECK_THAT(libero.error().message, Catch::Contains("no image from camera 'gripper'"));
  CHECK(image_roles(OpenpiLayout::aloha).size() == 4);
  CHECK_FALSE(parse_openpi_layout("bridge").has_value());
  co_return;
}

CO_TEST_CASE("openpi: a server exception (text frame, close 1011) is the call's error with the traceback",
             "[policy][openpi]") {
  OpenpiPolicy policy(co.clock, openpi("/libero/exception"));
  auto chunk = co_await policy.infer(observation(1, 7), "pick the lime");
  REQUIRE_FALSE(chunk.has_value());
  CHECK(chunk.error().code == errc::adapter_failure);
  CHECK_THAT(chunk.error().message, Catch::Contains("CUDA out of memory (a fixture's exception)"));
  CHECK_THAT(chunk.error().message, Catch::Contains("Traceback"));
  CHECK(policy.counters().attempts == 1);  // not sent again: it would raise again
}

CO_TEST_CASE("openpi: a connection dropped mid-episode is reopened and this call's observation sent again",
             "[policy][openpi]") {
  OpenpiPolicy policy(co.clock, openpi("/libero/drop/" + std::to_string(::getpid())));
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  REQUIRE((co_await policy.connect()).has_value());
  Observation obs = observation(1, 7);
  obs.arms[0].ee_pose.translation().x() = 0.75;  // the current observation, which the resend must carry
  auto chunk = co_await policy.infer(obs, "pick the lime");
  REQUIRE(chunk.has_value());
  CHECK(chunk->actions(0, 1) == Approx(0.75));
  CHECK(chunk->actions(0, 4) == 1);  // the first call on the new connection
  CHECK(policy.counters().reconnects == 1);
  REQUIRE(attempts.size() == 2);
  CHECK(attempts[0].retried);
  CHECK_FALSE(attempts[0].error.empty());
  CHECK(attempts[1].error.empty());
}

// The fixture's replies say which observation of which connection they answer: actions(0, 4) is the observation's
// number on its connection, actions(0, 5) the connection's; a reply nobody asked for has 999 in actions(0, 0).
CO_TEST_CASE("openpi: a second reply to one observation is never executed as the answer to the next",
             "[policy][openpi]") {
  OpenpiPolicy policy(co.clock, openpi("/libero/double_reply/" + std::to_string(::getpid())));
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  Observation obs = observation(1, 7);
  obs.arms[0].ee_pose.translation().x() = 0.5;
  auto first = co_await policy.infer(obs, "pick the lime");
  REQUIRE(first.has_value());
  CHECK(first->actions(0, 0) != 999);
  CHECK(first->actions(0, 4) == 1);
  obs.arms[0].ee_pose.translation().x() = 0.75;  // the robot moved: the second call must answer this observation
  auto second = co_await policy.infer(obs, "pick the lime");
  REQUIRE(second.has_value());
  CHECK(second->actions(0, 0) != 999);
  CHECK(second->actions(0, 1) == Approx(0.75));
  CHECK(second->actions(0, 4) == 1);  // the first observation of a new connection
  CHECK(policy.counters().reconnects == 1);
  CHECK(policy.counters().refused == 1);
  REQUIRE(attempts.size() == 3);  // the reply, the violation (retried on a new connection), the resent observation
  CHECK(attempts[1].retried);
  CHECK_THAT(attempts[1].error, Catch::Contains("while no request was outstanding"));
  CHECK(attempts[2].reconnected);
  CHECK(attempts[2].error.empty());
}

CO_TEST_CASE("openpi: a reply before any request is dropped with its connection, never executed", "[policy][openpi]") {
  OpenpiPolicy policy(co.clock, openpi("/libero/early_reply/" + std::to_string(::getpid())));
  Observation obs = observation(1, 7);
  obs.arms[0].ee_pose.translation().x() = 0.6;
  auto chunk = co_await policy.infer(obs, "pick the lime");
  REQUIRE(chunk.has_value());
  CHECK(chunk->actions(0, 0) != 999);
  CHECK(chunk->actions(0, 1) == Approx(0.6));
  CHECK(policy.counters().reconnects == 1);
  CHECK(policy.counters().refused == 1);
}

CO_TEST_CASE("openpi: a reply that comes after its call timed out is not read as the next call's", "[policy][openpi]") {
  OpenpiOptions o = openpi("/libero/late_reply/2/" + std::to_string(::getpid()));  // answered after 2 s, once
  o.timeout = std::chrono::milliseconds(800);
  OpenpiPolicy policy(co.clock, o);
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  Observation obs = observation(1, 7);
  obs.arms[0].ee_pose.translation().x() = 0.5;
  auto timed_out = co_await policy.infer(obs, "pick the lime");
  REQUIRE_FALSE(timed_out.has_value());
  CHECK(timed_out.error().code == errc::timeout);
  REQUIRE_FALSE(attempts.empty());
  CHECK_FALSE(attempts.back().error.empty());  // the deadline is in the trace, as a failed attempt
  obs.arms[0].ee_pose.translation().x() = 0.9;
  auto next = co_await policy.infer(obs, "pick the lime");
  REQUIRE(next.has_value());
  CHECK(next->actions(0, 1) == Approx(0.9));  // its own observation's answer, never the late one's (0.5)
  CHECK(next->actions(0, 4) == 1);
  CHECK(attempts.back().reconnected);
}

CO_TEST_CASE("openpi: a call cancelled by its caller is abandoned and its late reply never answers the next call",
             "[policy][openpi][cancel]") {
  using namespace asio::experimental::awaitable_operators;
  OpenpiPolicy policy(co.clock, openpi("/libero/late_reply/2/cancel" + std::to_string(::getpid())));
  Observation obs = observation(1, 7);
  obs.arms[0].ee_pose.translation().x() = 0.5;
  asio::steady_timer estop(co.context, std::chrono::milliseconds(300));  // the reply comes after 2 s
  auto call = policy.infer(obs, "pick the lime");
  auto winner = co_await (std::move(call) || estop.async_wait(asio::use_awaitable));
  CHECK(winner.index() == 1);  // the stop won: the inference was cancelled, nothing was executed
  obs.arms[0].ee_pose.translation().x() = 0.9;
  auto next = co_await policy.infer(obs, "pick the lime");
  REQUIRE(next.has_value());
  CHECK(next->actions(0, 1) == Approx(0.9));  // its own observation's answer, on a new connection
  CHECK(next->actions(0, 4) == 1);
}

CO_TEST_CASE("openpi: endless continuation frames are refused at the message limit", "[policy][openpi]") {
  OpenpiOptions o = openpi("/libero/endless_fragments");
  o.max_message_bytes = 8u << 20;
  OpenpiPolicy policy(co.clock, o);
  auto chunk = co_await policy.infer(observation(1, 7), "pick the lime");
  REQUIRE_FALSE(chunk.has_value());
  CHECK_THAT(chunk.error().message, Catch::Contains("a message is longer than 8388608 bytes"));
  if (!test::peak_memory_measurable) co_return;                          // measured in the plain build (test.sh)
  OpenpiPolicy at_limit(co.clock, openpi("/libero/endless_fragments"));  // the default limit, 64 MB
  REQUIRE(test::reset_peak());
  const long before = test::status_kib("VmRSS:");
  auto refused = co_await at_limit.infer(observation(1, 7), "pick the lime");
  const long peak = test::status_kib("VmHWM:");
  REQUIRE_FALSE(refused.has_value());
  const double raised_mb = (peak - before) / 1024.0;
  std::printf("peak memory of endless fragments at the 64 MB message limit: +%.1f MB\n", raised_mb);
  CHECK(raised_mb < 64 + 8);  // the message up to its limit, never a second copy of it
}

CO_TEST_CASE("openpi: slow replies, NaN and wrong shapes are never executed", "[policy][openpi]") {
  OpenpiOptions slow = openpi("/libero/slow");
  slow.timeout = std::chrono::milliseconds(300);  // the fixture answers after 2 s
  OpenpiPolicy late(co.clock, slow);
  auto timed_out = co_await late.infer(observation(1, 7), "pick the lime");
  REQUIRE_FALSE(timed_out.has_value());
  CHECK(timed_out.error().code == errc::timeout);
  for (const auto& [mode, words] :
       std::vector<std::pair<std::string, std::string>>{{"nan", "non-finite action (step 2, dimension 1)"},
                                                        {"wrong_shape", "sent 3-D actions; 7-D were expected"}}) {
    CAPTURE(mode);
    OpenpiPolicy policy(co.clock, openpi("/libero/" + mode));
    auto chunk = co_await policy.infer(observation(1, 7), "pick the lime");
    REQUIRE_FALSE(chunk.has_value());
    CHECK(chunk.error().code == errc::invalid_reply);
    CHECK_THAT(chunk.error().message, Catch::Contains(words));
    CHECK(policy.counters().refused == 1);
  }
}

CO_TEST_CASE("openpi: pings, fragmented replies, float64 actions and the API key header", "[policy][openpi]") {
  for (const char* mode : {"ping", "fragmented", "f8"}) {
    CAPTURE(mode);
    OpenpiOptions o = openpi(std::string("/libero/") + mode);
    o.url = "ws://localhost:" + std::to_string(openpi_server().port()) + "/libero/" + mode;  // a name to resolve
    OpenpiPolicy policy(co.clock, o);
    auto chunk = co_await policy.infer(observation(1, 7), "pick the lime");
    REQUIRE(chunk.has_value());
    CHECK(chunk->actions(0, 1) == Approx(0.25));
  }
  OpenpiOptions no_key = openpi("/libero/auth");
  OpenpiPolicy refused(co.clock, no_key);
  auto denied = co_await refused.infer(observation(1, 7), "pick the lime");
  REQUIRE_FALSE(denied.has_value());
  CHECK_THAT(denied.error().message, Catch::Contains("refused the connection"));
  CHECK_THAT(denied.error().message, Catch::Contains("code 1008: bad api key"));
  CHECK(refused.counters().attempts == 1);  // a refused key is not tried again
  OpenpiOptions with_key = openpi("/libero/auth");
  with_key.api_key = "secret";
  OpenpiPolicy allowed(co.clock, with_key);
  CHECK((co_await allowed.infer(observation(1, 7), "pick the lime")).has_value());
}

CO_TEST_CASE("openpi: a server that is not there fails within the call's deadline, naming the URL",
             "[policy][openpi]") {
  OpenpiOptions o;
  o.url = "ws://127.0.0.1:1/";  // nothing listens on port 1
  o.timeout = std::chrono::milliseconds(400);
  o.backoff_initial = std::chrono::milliseconds(50);
  OpenpiPolicy policy(co.clock, o);
  const auto start = std::chrono::steady_clock::now();
  auto chunk = co_await policy.infer(observation(1, 7), "pick the lime");
  REQUIRE_FALSE(chunk.has_value());
  CHECK_THAT(chunk.error().message, Catch::Contains("127.0.0.1:1"));
  CHECK(policy.counters().attempts >= 2);  // it kept trying, with backoff
  CHECK(std::chrono::steady_clock::now() - start < std::chrono::seconds(5));
}

CO_TEST_CASE("openpi: a server whose metadata declares rtc_prefix gets the prefix, and others never see it",
             "[policy][openpi][rtc]") {
  ActionPrefix prefix;
  prefix.actions =
      Eigen::MatrixXd::NullaryExpr(3, 7, [](Eigen::Index r, Eigen::Index c) { return 0.5 + 0.01 * r + 0.1 * c; });
  prefix.continuation = Eigen::MatrixXd::Constant(2, 7, -0.25);
  OpenpiOptions o = openpi("/libero/rtc");
  o.condition_on_prefix = true;
  OpenpiPolicy policy(co.clock, o);
  CHECK_FALSE(policy.conditions_on_prefix());  // before the metadata frame
  REQUIRE((co_await policy.infer(observation(1, 7), "put the bowl on the plate")).has_value());
  REQUIRE(policy.conditions_on_prefix());
  auto chunk = co_await policy.infer(observation(1, 7), "put the bowl on the plate", prefix);
  REQUIRE(chunk.has_value());
  CHECK(chunk->actions.topRows(3).isApprox(prefix.actions, 1e-6));  // float32 on the wire
  CHECK(chunk->actions(4, 3) == Approx(0.04 + 0.003));
  co_await policy.close();
  // The fixture answers the extension with an exception in every other mode: these calls succeed only if the
  // client left it out.
  for (const bool condition : {true, false}) {
    CAPTURE(condition);
    OpenpiOptions plain = openpi(condition ? "/libero/ok" : "/libero/rtc");
    plain.condition_on_prefix = condition;
    OpenpiPolicy other(co.clock, plain);
    REQUIRE((co_await other.connect()).has_value());
    CHECK_FALSE(other.conditions_on_prefix());
    auto reply = co_await other.infer(observation(1, 7), "put the bowl on the plate", prefix);
    REQUIRE(reply.has_value());
    CHECK(reply->actions(0, 2) == 25);  // the fixture's own row 0 (the prompt's length)
    co_await other.close();
  }
}
