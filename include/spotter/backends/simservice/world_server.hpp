#pragma once
// `spotter serve-world`: the embedded MuJoCo tabletop world behind the simulator-service protocol
// (docs/simulator-protocol.md), so that an evaluation through the protocol can be compared with the in-process
// world line by line, and so that other programs can drive the world over HTTP. One world per session, any number
// of sessions up to a cap; the success predicate and the scripted stand-in's privileged state on a second port.
// Hostile or broken clients cost bounded resources: a whole request header must arrive within `header_timeout`, a
// whole body within `body_timeout` (bytes trickling in do not extend either), at most `max_connections` per port
// are served (more are answered 503), and requests run on `threads` workers per port while one io thread keeps
// reading, answering and accepting (src/simservice/http_server.hpp).
#include <chrono>
#include <memory>
#include <string>

#include "spotter/core/error.hpp"

namespace spotter::simservice {

struct WorldServerOptions {
  std::string host = "127.0.0.1";
  int port = 0;         // 0: any free port
  int oracle_port = 0;  // 0: any free port
  int image_px = 128;   // square camera images
  int max_sessions = 8;
  std::chrono::seconds idle_timeout{600};            // a session unused this long is closed when a new one is opened
  int threads = 8;                                   // request threads per port (each session is used by one at a time)
  bool log_requests = false;                         // one line per request on stderr
  int max_connections = 256;                         // per port, at once; more are answered 503 and closed
  std::chrono::milliseconds header_timeout{10'000};  // the whole request header (and a keep-alive's idle wait)
  std::chrono::milliseconds body_timeout{60'000};    // the whole request body; and the whole reply
};

class WorldServer {
 public:
  /// Binds both ports and starts serving on threads of its own. A port another server holds is refused ("port P
  /// is in use"), never shared.
  static result<std::unique_ptr<WorldServer>> start(const WorldServerOptions& options);
  ~WorldServer();  // stops, joins, closes every session
  WorldServer(const WorldServer&) = delete;
  WorldServer& operator=(const WorldServer&) = delete;

  int port() const noexcept;
  int oracle_port() const noexcept;
  std::string url() const;         // http://host:port
  std::string oracle_url() const;  // http://host:oracle_port
  std::size_t sessions() const;    // open now
  std::size_t requests() const;    // served so far, both ports

 private:
  struct Impl;
  explicit WorldServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace spotter::simservice
