#pragma once
// An HTTP client on the io_context: libcurl's multi interface driven by Asio (no thread per request). Each
// request is an awaitable with its own deadline; connections are kept alive and reused; TLS verification is on
// unless turned off; proxies come from the usual environment variables (never for loopback); response bodies
// are bounded. Compiled in spotter::transport, so libcurl stays out of users' headers.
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
#include "spotter/core/time.hpp"

namespace spotter::transport {

struct HttpRequest {
  std::string method = "POST";
  std::string url;
  std::vector<std::pair<std::string, std::string>> headers;  // e.g. {"content-type", "application/json"}
  std::string body;
  duration timeout = std::chrono::seconds(120);  // the whole transfer, connection included
};

struct HttpResponse {
  long status = 0;
  std::vector<std::pair<std::string, std::string>> headers;  // names in lower case
  std::string body;
  std::optional<std::string_view> header(std::string_view lower_case_name) const {
    for (const auto& [name, value] : headers)
      if (name == lower_case_name) return std::string_view(value);
    return std::nullopt;
  }
};

struct HttpOptions {
  // A larger body fails the request as an invalid reply, when its Content-Length arrives or when the bytes
  // received pass it; the body's buffer never grows past it. Header lines are bounded too (256 KB, 500 lines).
  std::size_t max_response_bytes = 16u << 20;
  bool verify_tls = true;
  duration connect_timeout = std::chrono::seconds(10);
  duration stall_after = std::chrono::seconds(60);  // no byte sent or received for this long: a named stall (0: off)
};

/// One client per io_context thread; not thread-safe (like the io_context's coroutines that use it).
class HttpClient {
 public:
  explicit HttpClient(asio::any_io_executor executor, HttpOptions options = {});
  ~HttpClient();
  HttpClient(const HttpClient&) = delete;
  HttpClient& operator=(const HttpClient&) = delete;

  /// Sends one request. Transport failures (refused, reset, deadline, oversized body) are errors; any HTTP
  /// status is a response. Errors say what went wrong with which URL; they never contain header values.
  /// Asio's per-operation cancellation (a cancellation slot bound to the awaiting coroutine) abandons the
  /// transfer and completes with errc::cancelled.
  task<result<HttpResponse>> send(HttpRequest request);

  /// Fails every request in flight with errc::cancelled (they complete on the executor).
  void cancel_all();

  std::size_t in_flight() const noexcept;
  /// Connections opened so far (keep-alive reuse shows as fewer connections than requests).
  std::size_t connections_opened() const noexcept;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

}  // namespace spotter::transport
