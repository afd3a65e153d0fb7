// Retries against a real server on 127.0.0.1: 429 with retry-after-ms / retry-after, 5xx with backoff,
// x-should-retry, and what is not retried. The clock is a test double that records the sleeps.
#include "spotter/transport/retry.hpp"

#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/io_context.hpp>
#include <atomic>
#include <catch2/catch.hpp>

#include "co_test.hpp"
#include "vlm/clock_double.hpp"
#include "vlm/loopback_server.hpp"

using namespace spotter;
using namespace spotter::transport;
using spotter::testing::LoopbackServer;
using spotter::testing::ServerReply;
using spotter::testing::ServerRequest;

namespace {
struct Outcome {
  result<HttpResponse> response;
  Attempts attempts;
  std::vector<duration> slept;
};

Outcome send(const std::string& url, RetryOptions options = {}) {
  asio::io_context context;
  HttpClient client(context.get_executor());
  spotter::testing::ManualClockDouble clock{context};
  std::mt19937_64 rng(7);
  Outcome out{fail(errc::unavailable, "not run"), {}, {}};
  HttpRequest request;
  request.url = url;
  request.body = "{}";
  out.response = test::co_run(clock, send_with_retries(client, request, clock, options, rng, &out.attempts));
  out.slept = clock.slept;
  return out;
}

// Fails `failures` times with the given reply, then answers 200.
LoopbackServer::Handler failing(int failures, ServerReply failure) {
  auto seen = std::make_shared<std::atomic<int>>(0);
  return [seen, failures, failure](const ServerRequest&) {
    if ((*seen)++ < failures) return failure;
    ServerReply ok;
    ok.body = "fine";
    return ok;
  };
}
}  // namespace

TEST_CASE("429 with retry-after-ms, then retry-after in seconds, is retried after the server's delay", "[vlm][retry]") {
  ServerReply limited;
  limited.status = 429;
  limited.headers.emplace_back("retry-after-ms", "250");
  LoopbackServer server(failing(1, limited));
  auto out = send(server.url("/"));
  REQUIRE(out.response);
  CHECK(out.response->status == 200);
  CHECK(out.attempts.count == 2);
  REQUIRE(out.slept.size() == 1);
  CHECK(out.slept[0] == std::chrono::milliseconds(250));

  ServerReply later;
  later.status = 429;
  later.headers.emplace_back("retry-after", "2");
  LoopbackServer second(failing(1, later));
  auto out2 = send(second.url("/"));
  REQUIRE(out2.slept.size() == 1);
  CHECK(out2.slept[0] == std::chrono::seconds(2));
}

TEST_CASE("503 twice is retried with exponential backoff and jitter, then succeeds", "[vlm][retry]") {
  ServerReply down;
  down.status = 503;
  LoopbackServer server(failing(2, down));
  auto out = send(server.url("/"));
  REQUIRE(out.response);
  CHECK(out.response->status == 200);
  CHECK(out.attempts.count == 3);
  REQUIRE(out.slept.size() == 2);
  CHECK(out.slept[0] > std::chrono::milliseconds(374));  // 0.5 s * (1 - 0.25 jitter)
  CHECK(out.slept[0] <= std::chrono::milliseconds(500));
  CHECK(out.slept[1] > std::chrono::milliseconds(749));  // 1 s * (1 - 0.25 jitter)
  CHECK(out.slept[1] <= std::chrono::seconds(1));
}

TEST_CASE("retries are bounded, and 400 or x-should-retry: false are not retried", "[vlm][retry]") {
  ServerReply broken;
  broken.status = 500;
  LoopbackServer always(failing(100, broken));
  auto out = send(always.url("/"));
  REQUIRE(out.response);
  CHECK(out.response->status == 500);  // the last outcome, recorded by the caller
  CHECK(out.attempts.count == 3);

  ServerReply image_limit;
  image_limit.status = 400;
  image_limit.body = R"({"error":{"message":"At most 4 image(s) may be provided in one prompt."}})";
  LoopbackServer bad(failing(100, image_limit));
  CHECK(send(bad.url("/")).attempts.count == 1);

  ServerReply told;
  told.status = 503;
  told.headers.emplace_back("x-should-retry", "false");
  LoopbackServer no(failing(100, told));
  CHECK(send(no.url("/")).attempts.count == 1);
}

TEST_CASE("an over-long or unparseable retry-after falls back to the backoff", "[vlm][retry]") {
  RetryOptions o;
  HttpResponse r;
  r.headers.emplace_back("retry-after", "600");
  CHECK(retry_delay(&r, 0, o, 0.0) == std::chrono::milliseconds(500));
  r.headers = {{"retry-after", "Wed, 21 Oct 2026 07:28:00 GMT"}};
  CHECK(retry_delay(&r, 3, o, 0.0) == std::chrono::seconds(4));
  CHECK(retry_delay(nullptr, 10, o, 0.0) == std::chrono::seconds(8));  // capped
}

TEST_CASE("a refused connection is retried, then reported", "[vlm][retry]") {
  int port = 0;
  {
    LoopbackServer gone([](const ServerRequest&) { return ServerReply{}; });
    port = std::stoi(gone.url().substr(gone.url().rfind(':') + 1));
  }
  auto out = send("http://127.0.0.1:" + std::to_string(port) + "/");
  REQUIRE_FALSE(out.response);
  CHECK(out.response.error().code == errc::unavailable);
  CHECK(out.attempts.count == 3);
}
