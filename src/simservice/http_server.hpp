#pragma once
// The HTTP/1.1 server under `spotter serve-world` (src/simservice/http_server.cpp): private to spotter::simservice.
// One io thread reads and writes every connection; each listener hands its requests to its own pool of worker
// threads, where the handler may block (a world steps on the CPU). What a client may cost is bounded: the whole
// request header must arrive within `header_timeout` of the server starting to wait for it, the whole body within
// `body_timeout`, the header holds at most `max_header_bytes` bytes and `max_header_lines` fields, the body at most
// `max_body_bytes` (a larger declared Content-Length is answered 413 before any of it is read), and a listener
// serves at most `max_connections` connections at once (more are answered 503 and closed).
#include <chrono>
#include <cstddef>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/core/error.hpp"

namespace spotter::simservice::http {

struct Request {
  std::string method;  // as sent: "GET", "POST", ... (a HEAD's reply is sent without its body)
  std::string path;    // the target without its query
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  // names in lower case
};

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
};

struct Limits {
  std::chrono::milliseconds header_timeout{10'000};  // the whole header; also how long an idle keep-alive waits
  std::chrono::milliseconds body_timeout{60'000};    // the whole body; and, separately, the whole reply
  std::size_t max_header_bytes = 64u << 10;          // request line and header fields
  int max_header_lines = 100;                        // header fields
  std::size_t max_body_bytes = 64u << 20;
  int max_connections = 256;  // per listener; also its listen backlog
};

/// Runs on a worker thread; may block. An exception becomes a 500.
using Handler = std::function<Response(const Request&)>;
/// One line per request, on the io thread.
using Logger = std::function<void(const Request&, const Response&)>;

/// The JSON error body of the simulator-service protocol: {"error": {"method", "code", "message"}}.
using ErrorBody = std::function<std::string(std::string_view method, std::string_view code, std::string_view message)>;

class Server {
 public:
  Server(Limits limits, ErrorBody error_body, Logger logger = nullptr);
  ~Server();  // stop()
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Binds host:port (0: any free port) with SO_REUSEADDR but not SO_REUSEPORT, so that a port another server
  /// holds is refused ("port P is in use"), and serves it with `threads` workers once start() is called. `what`
  /// names the port in errors. Returns the bound port. Call before start().
  result<int> listen(const std::string& host, int port, Handler handler, int threads, std::string_view what);
  /// Starts the io thread.
  void start();
  /// Closes the listeners and every connection, lets requests already handed to workers finish, joins.
  void stop();

  struct Impl;  // http_server.cpp

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace spotter::simservice::http
