// The HTTP transport against a real server on 127.0.0.1: replies, keep-alive, concurrency on one thread,
// deadlines, bounded bodies, resets, refused connections, cancellation.
#include "spotter/transport/http.hpp"

#include <asio/bind_cancellation_slot.hpp>
#include <asio/cancellation_signal.hpp>
#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/io_context.hpp>
#include <catch2/catch.hpp>
#include <functional>

#include "co_test.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::transport;
using spotter::testing::Gate;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {

HttpRequest post(const std::string& url, std::string body, duration timeout = std::chrono::seconds(10)) {
  HttpRequest r;
  r.url = url;
  r.body = std::move(body);
  r.headers.emplace_back("content-type", "application/json");
  r.timeout = timeout;
  return r;
}

// (Handlers are named functions, not lambdas: g++ 12 warns wrongly about lambdas inside coroutine bodies.)
ServerReply held_reply(const std::shared_ptr<Gate>& gate) {
  ServerReply r;
  r.hold = gate;
  r.body = "late";
  return r;
}
ServerReply faulty(const ServerRequest& request) {
  ServerReply r;
  r.body = std::string(4000, 'y');
  if (request.target == "/cut") r.cut_after_bytes = 100;
  if (request.target == "/reset") r.reset = true;
  return r;
}
ServerReply in_pieces(const ServerRequest&) {
  ServerReply r;
  r.body = std::string(1000, 'z');
  r.in_pieces = true;
  return r;
}
ServerReply echo(const ServerRequest& request) {
  ServerReply reply;
  reply.body = request.method + " " + request.target + " " + request.body;
  reply.headers.emplace_back("x-seen-type", request.header("content-type"));
  return reply;
}
int closed_port() {
  LoopbackServer gone(echo);
  return std::stoi(gone.url().substr(gone.url().rfind(':') + 1));
}
}  // namespace

CO_TEST_CASE("a POST gets the server's status, headers and body", "[vlm][http]") {
  LoopbackServer server(echo);
  HttpClient client(co.context.get_executor());
  auto response = co_await client.send(post(server.url("/v1/chat/completions"), R"({"a":1})"));
  REQUIRE(response);
  CHECK(response->status == 200);
  CHECK(response->body == R"(POST /v1/chat/completions {"a":1})");
  CHECK(response->header("x-seen-type") == std::optional<std::string_view>("application/json"));
  CHECK(server.received().at(0).header("expect").empty());  // no 100-continue round trip
}

CO_TEST_CASE("sequential requests reuse one kept-alive connection", "[vlm][http]") {
  LoopbackServer server(echo);
  HttpClient client(co.context.get_executor());
  for (int i = 0; i < 10; ++i) {
    auto response = co_await client.send(post(server.url("/x"), std::to_string(i)));
    REQUIRE(response);
    CHECK(response->body == "POST /x " + std::to_string(i));
  }
  CHECK(client.connections_opened() == 1);
  CHECK(server.requests() == 10);
  CHECK(server.connections() == 1);
}

TEST_CASE("64 concurrent requests over one io_context thread all complete with their own replies", "[vlm][http]") {
  LoopbackServer server(echo);
  asio::io_context context;
  HttpClient client(context.get_executor());
  int correct = 0;
  for (int i = 0; i < 64; ++i) {
    auto one = [&client, &server, &correct, i]() -> task<void> {
      auto response = co_await client.send(post(server.url("/n"), std::to_string(i)));
      if (response && response->status == 200 && response->body == "POST /n " + std::to_string(i)) ++correct;
    };
    asio::co_spawn(context, one, asio::detached);
  }
  context.run();
  CHECK(correct == 64);
  CHECK(client.in_flight() == 0);
  CHECK(server.requests() == 64);
}

CO_TEST_CASE("a reply slower than the deadline fails with timeout, naming the URL", "[vlm][http]") {
  auto late = std::make_shared<Gate>();  // the reply comes only after the client has given up
  LoopbackServer server(std::bind(held_reply, late));
  HttpClient client(co.context.get_executor());
  auto response = co_await client.send(post(server.url("/slow?key=secret"), "{}", std::chrono::milliseconds(150)));
  late->release();
  REQUIRE_FALSE(response);
  CHECK(response.error().code == errc::timeout);
  CHECK(late->waiting() == 1);  // the server was still holding the reply when the deadline passed
  CHECK_THAT(response.error().message, Catch::Contains("/slow"));
  CHECK_THAT(response.error().message, !Catch::Contains("secret"));  // no query string in errors
}

TEST_CASE("a body larger than the bound fails the request instead of growing memory", "[vlm][http]") {
  LoopbackServer server([](const ServerRequest&) {
    ServerReply r;
    r.body.assign(3u << 20, 'x');
    return r;
  });
  asio::io_context context;
  HttpOptions options;
  options.max_response_bytes = 1u << 20;
  HttpClient client(context.get_executor(), options);
  std::optional<result<HttpResponse>> outcome;
  auto one = [&]() -> task<void> { outcome = co_await client.send(post(server.url("/huge"), "{}")); };
  asio::co_spawn(context, one, asio::detached);
  context.run();
  REQUIRE(outcome);
  REQUIRE_FALSE(*outcome);
  CHECK_THAT(outcome->error().message, Catch::Contains("larger than 1048576 bytes"));
}

CO_TEST_CASE("a truncated body, a reset connection and a refused connection are transport errors", "[vlm][http]") {
  LoopbackServer server(faulty);
  HttpClient client(co.context.get_executor());
  auto cut = co_await client.send(post(server.url("/cut"), "{}"));
  REQUIRE_FALSE(cut);
  CHECK(cut.error().code == errc::unavailable);
  auto reset = co_await client.send(post(server.url("/reset"), "{}"));
  REQUIRE_FALSE(reset);
  CHECK(reset.error().code == errc::unavailable);
  // The client goes on working after both.
  auto fine = co_await client.send(post(server.url("/fine"), "{}"));
  REQUIRE(fine);
  CHECK(fine->body.size() == 4000);
  auto refused = co_await client.send(post("http://127.0.0.1:" + std::to_string(closed_port()) + "/", "{}"));
  REQUIRE_FALSE(refused);
  CHECK(refused.error().code == errc::unavailable);
}

CO_TEST_CASE("a body sent in pieces arrives whole", "[vlm][http]") {
  LoopbackServer server(in_pieces);
  HttpClient client(co.context.get_executor());
  auto response = co_await client.send(post(server.url("/pieces"), "{}"));
  REQUIRE(response);
  CHECK(response->body == std::string(1000, 'z'));
}

TEST_CASE("cancel_all fails the requests in flight with cancelled", "[vlm][http]") {
  auto held = std::make_shared<Gate>();  // released only after the cancellation: no race with a real delay
  LoopbackServer server([held](const ServerRequest&) {
    ServerReply r;
    r.hold = held;
    return r;
  });
  asio::io_context context;
  HttpClient client(context.get_executor());
  int cancelled = 0;
  for (int i = 0; i < 3; ++i) {
    auto one = [&]() -> task<void> {
      auto response = co_await client.send(post(server.url("/wait"), "{}"));
      if (!response && response.error().code == errc::cancelled) ++cancelled;
    };
    asio::co_spawn(context, one, asio::detached);
  }
  // Cancel once the server holds all three requests.
  auto canceller = [&]() -> task<void> {
    while (held->waiting() < 3) co_await asio::post(context, asio::use_awaitable);
    client.cancel_all();
  };
  asio::co_spawn(context, canceller, asio::detached);
  context.run();
  held->release();
  CHECK(cancelled == 3);
  CHECK(client.in_flight() == 0);
}

TEST_CASE("a request abandoned through its cancellation slot completes with cancelled, others go on", "[vlm][http]") {
  auto held = std::make_shared<Gate>();  // the slow reply waits until the cancellation is done
  LoopbackServer server([held](const ServerRequest& request) {
    ServerReply r;
    if (request.target == "/slow") r.hold = held;
    r.body = "done";
    return r;
  });
  asio::io_context context;
  HttpClient client(context.get_executor());
  asio::cancellation_signal cancel;
  std::optional<result<HttpResponse>> slow, quick;
  auto slow_one = [&]() -> task<void> { slow = co_await client.send(post(server.url("/slow"), "{}")); };
  auto quick_one = [&]() -> task<void> {
    quick = co_await client.send(post(server.url("/quick"), "{}"));
    while (held->waiting() < 1) co_await asio::post(context, asio::use_awaitable);
    cancel.emit(asio::cancellation_type::terminal);  // the slow one is still held by the server
  };
  asio::co_spawn(context, slow_one, asio::bind_cancellation_slot(cancel.slot(), asio::detached));
  asio::co_spawn(context, quick_one, asio::detached);
  context.run();
  held->release();
  REQUIRE(quick);
  REQUIRE(*quick);
  CHECK((*quick)->body == "done");
  REQUIRE(slow);
  REQUIRE_FALSE(*slow);
  CHECK(slow->error().code == errc::cancelled);
  CHECK(client.in_flight() == 0);
}
