// The HTTP/1.1 server under `spotter serve-world` (src/simservice/http_server.hpp), on standalone Asio.
//
// Why hand-written: `spotter serve-world` must stay responsive while hostile clients hold connections open (issue
// 23), which needs a deadline on a whole request header and on a whole body, not per byte, and a connection limit.
// No Debian 12 library offers an asynchronous HTTP server with such deadlines on standalone Asio: cpp-httplib
// 0.11.4 (the previous server) restarts its read timeout with every byte, serves each connection on one thread of
// a fixed pool (8 slow clients blocked everything) and binds with SO_REUSEPORT; Boost.Beast needs Boost.Asio, a
// second Asio beside the one the project uses. What is needed of HTTP here is small (the simulator-service
// protocol: Content-Length bodies, keep-alive, no chunked requests), so it is written out below.
//
// Threads: one io thread owns every socket, timer and connection (no locks: nothing here is shared with other
// threads except a request handed to a worker and the reply handed back, through Asio's queues). Each listener
// runs its handler on its own pool of worker threads, so that a world stepping on the CPU never blocks the io
// thread, and the io thread keeps reading headers, answering errors and accepting while the workers compute.
//
// Deadlines: a connection has one timer. It is armed once for the whole header (from the moment the server waits
// for a request: an idle keep-alive connection is closed when it expires), once for the whole body and once for
// the whole reply; when it fires, the connection's pending operation is cancelled. Bytes arriving slowly do not
// extend it.
#include "http_server.hpp"

#include <fmt/format.h>

#include <array>
#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/executor_work_guard.hpp>
#include <asio/io_context.hpp>
#include <asio/ip/tcp.hpp>
#include <asio/post.hpp>
#include <asio/read.hpp>
#include <asio/redirect_error.hpp>
#include <asio/steady_timer.hpp>
#include <asio/thread_pool.hpp>
#include <asio/use_awaitable.hpp>
#include <asio/write.hpp>
#include <cctype>
#include <cstdio>
#include <exception>
#include <future>
#include <optional>
#include <thread>
#include <unordered_set>

#include "spotter/transport/header_text.hpp"

namespace spotter::simservice::http {
namespace {

using asio::ip::tcp;
using steady = std::chrono::steady_clock;
template <class T>
using awaitable = asio::awaitable<T>;

/// How long a connection the server closes is drained (read and discarded) after its last reply, so that the
/// client reads that reply before the kernel answers the client's unread bytes with a reset.
constexpr std::chrono::seconds linger_time{2};

std::string_view reason(int status) {
  switch (status) {
    case 100:
      return "Continue";
    case 200:
      return "OK";
    case 400:
      return "Bad Request";
    case 404:
      return "Not Found";
    case 408:
      return "Request Timeout";
    case 409:
      return "Conflict";
    case 413:
      return "Content Too Large";
    case 431:
      return "Request Header Fields Too Large";
    case 500:
      return "Internal Server Error";
    case 501:
      return "Not Implemented";
    case 503:
      return "Service Unavailable";
    case 505:
      return "HTTP Version Not Supported";
    default:
      return status < 300 ? "OK" : status < 500 ? "Client Error" : "Server Error";
  }
}

bool is_tchar(char c) {  // RFC 9110 token characters
  const auto u = static_cast<unsigned char>(c);
  if (std::isalnum(u) != 0) return true;
  return std::string_view("!#$%&'*+-.^_`|~").find(c) != std::string_view::npos;
}

bool is_token(std::string_view s) {
  if (s.empty()) return false;
  for (char c : s)
    if (!is_tchar(c)) return false;
  return true;
}

using transport::ascii_lower;
using transport::trim_ows;

/// Whether a comma-separated header value holds `token` (case-insensitive).
bool has_token(std::string_view list, std::string_view token) {
  while (!list.empty()) {
    const auto comma = list.find(',');
    if (ascii_lower(trim_ows(list.substr(0, comma))) == token) return true;
    if (comma == std::string_view::npos) break;
    list.remove_prefix(comma + 1);
  }
  return false;
}

/// A request the server answers itself with an error, and closes.
struct Refusal {
  int status = 400;
  std::string code = "invalid_input";
  std::string message;
};

/// What the header says about the exchange.
struct Head {
  Request request;
  std::size_t content_length = 0;
  bool keep_alive = true;
  bool expect_continue = false;
};

/// Parses a complete header (request line and fields, without the final empty line's CRLF).
std::optional<Refusal> parse_head(std::string_view text, const Limits& limits, Head& head) {
  const auto line_end = text.find("\r\n");
  const std::string_view line = text.substr(0, line_end);
  const auto sp1 = line.find(' ');
  const auto sp2 = sp1 == std::string_view::npos ? sp1 : line.find(' ', sp1 + 1);
  if (sp2 == std::string_view::npos || line.find(' ', sp2 + 1) != std::string_view::npos)
    return Refusal{400, "invalid_input", "the request line is not METHOD TARGET HTTP/1.1"};
  const std::string_view method = line.substr(0, sp1), target = line.substr(sp1 + 1, sp2 - sp1 - 1),
                         version = line.substr(sp2 + 1);
  if (!is_token(method)) return Refusal{400, "invalid_input", "the request's method is not a token"};
  if (target.empty() || target.front() != '/')
    return Refusal{400, "invalid_input", "the request's target is not a path starting with /"};
  for (char c : target)
    if (c < 0x21 || c > 0x7e) return Refusal{400, "invalid_input", "the request's target holds a byte outside ASCII"};
  head.request.method = std::string(method);
  head.request.path = std::string(target.substr(0, target.find('?')));
  if (version != "HTTP/1.1" && version != "HTTP/1.0") {
    if (version.size() == 8 && version.substr(0, 5) == "HTTP/")
      return Refusal{505, "invalid_input", fmt::format("{} is not served: HTTP/1.1 is", version)};
    return Refusal{400, "invalid_input", "the request line does not end with HTTP/1.1"};
  }
  const bool http10 = version == "HTTP/1.0";
  head.keep_alive = !http10;

  std::optional<std::size_t> length;
  std::string_view rest = line_end == std::string_view::npos ? std::string_view{} : text.substr(line_end + 2);
  while (!rest.empty()) {
    const auto end = rest.find("\r\n");
    const std::string_view field = rest.substr(0, end);
    rest = end == std::string_view::npos ? std::string_view{} : rest.substr(end + 2);
    if (field.front() == ' ' || field.front() == '\t')
      return Refusal{400, "invalid_input", "a header field is folded over two lines (obsolete, refused)"};
    const auto colon = field.find(':');
    if (colon == std::string_view::npos || !is_token(field.substr(0, colon)))
      return Refusal{400, "invalid_input", "a header line is not NAME: VALUE"};
    const std::string_view value = trim_ows(field.substr(colon + 1));
    for (char c : value)
      if ((static_cast<unsigned char>(c) < 0x20 && c != '\t') || c == 0x7f)
        return Refusal{400, "invalid_input", "a header value holds a control character"};
    std::string name = ascii_lower(field.substr(0, colon));
    if (name == "content-length") {
      // Digits only ("abc", "-1", "1,2", "+5" are refused); a length too large to hold is too large.
      if (value.empty() || value.find_first_not_of("0123456789") != std::string_view::npos)
        return Refusal{400, "invalid_input",
                       fmt::format("Content-Length '{}' is not a number of bytes", value.substr(0, 40))};
      std::size_t n = 0;
      for (char c : value) {
        const std::size_t digit = static_cast<std::size_t>(c - '0');
        n = n > (limits.max_body_bytes + 1) / 10 ? limits.max_body_bytes + 1 : n * 10 + digit;
      }
      if (length && *length != n)
        return Refusal{400, "invalid_input", "the request has two Content-Length headers that disagree"};
      length = n;
    } else if (name == "transfer-encoding") {
      return Refusal{501, "invalid_input", "Transfer-Encoding is not served: send the body with a Content-Length"};
    } else if (name == "connection") {
      if (has_token(value, "close")) head.keep_alive = false;
      if (http10 && has_token(value, "keep-alive")) head.keep_alive = true;
    } else if (name == "expect") {
      head.expect_continue = has_token(value, "100-continue");
    }
    head.request.headers.emplace_back(std::move(name), std::string(value));
  }
  head.content_length = length.value_or(0);
  if (head.content_length > limits.max_body_bytes)
    return Refusal{413, "too_large",
                   fmt::format("the request declares a body of more than {} bytes (at most {} are accepted)",
                               limits.max_body_bytes, limits.max_body_bytes)};
  return std::nullopt;
}

}  // namespace

struct Listener {
  Listener(asio::io_context& io, Handler h, int threads, std::string name)
      : acceptor(io), handler(std::move(h)), pool(static_cast<std::size_t>(threads)), what(std::move(name)) {}
  tcp::acceptor acceptor;
  Handler handler;
  asio::thread_pool pool;  // the handler's workers
  std::string what;        // "the protocol's port"
  int open = 0;            // connections served (io thread only)
  int refusing = 0;        // connections being answered 503 (io thread only)
};

struct Connection;

struct Server::Impl {
  Impl(Limits l, ErrorBody e, Logger g) : limits(l), error_body(std::move(e)), logger(std::move(g)) {}

  Limits limits;
  ErrorBody error_body;
  Logger logger;
  asio::io_context io;
  asio::executor_work_guard<asio::io_context::executor_type> work = asio::make_work_guard(io);
  std::vector<std::unique_ptr<Listener>> listeners;
  std::unordered_set<Connection*> connections;  // io thread only
  bool stopping = false;                        // io thread only
  std::thread thread;
  bool started = false, stopped = false;  // the owner's thread

  awaitable<void> accept(Listener& l);
  awaitable<void> serve(std::shared_ptr<Connection> c);
  awaitable<void> refuse(std::shared_ptr<Connection> c);
  awaitable<Response> handle(Listener& l, const Request& request);
  Response call(const Listener& l, const Request& request) const;
  awaitable<bool> reply(Connection& c, const Request& request, const Response& response, bool keep_alive);
  awaitable<void> close_after_error(Connection& c, const Request& request, const Refusal& refusal);
  awaitable<void> linger(Connection& c);
  Response error_response(std::string_view method, const Refusal& r) const {
    return Response{r.status, "application/json", error_body(method, r.code, r.message)};
  }
};

/// A connection, owned by its coroutine; its timer's wait holds it only weakly.
struct Connection : std::enable_shared_from_this<Connection> {
  Connection(Server::Impl& s, Listener& l, tcp::socket sock, bool is_counted)
      : server(s), listener(l), socket(std::move(sock)), timer(socket.get_executor()), counted(is_counted) {
    server.connections.insert(this);
    ++(counted ? listener.open : listener.refusing);
  }
  ~Connection() {
    server.connections.erase(this);
    --(counted ? listener.open : listener.refusing);
  }
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  Server::Impl& server;
  Listener& listener;
  tcp::socket socket;
  asio::steady_timer timer;
  bool counted;
  std::uint64_t generation = 0;  // of the current deadline
  bool expired = false;          // the current deadline has passed

  /// One deadline for what follows (a whole header, body or reply); it does not move when bytes arrive.
  void deadline(steady::duration after) {
    expired = false;
    const std::uint64_t g = ++generation;
    timer.expires_after(after);
    timer.async_wait([weak = weak_from_this(), g](std::error_code ec) {
      const auto self = weak.lock();
      if (ec || self == nullptr || self->generation != g) return;
      self->expired = true;
      std::error_code ignored;
      self->socket.cancel(ignored);  // the pending read or write ends with operation_aborted
    });
  }
  void no_deadline() {
    ++generation;
    expired = false;
    timer.cancel();
  }
  void close() {
    std::error_code ignored;
    socket.close(ignored);
    no_deadline();
  }

  /// A read under the current deadline: timed_out once it has passed (also when it passed just as bytes came).
  awaitable<std::size_t> read_some(asio::mutable_buffer into, std::error_code& ec) {
    if (expired) {
      ec = asio::error::timed_out;
      co_return 0;
    }
    const std::size_t n = co_await socket.async_read_some(into, asio::redirect_error(asio::use_awaitable, ec));
    if (expired) ec = asio::error::timed_out;
    co_return n;
  }
  /// All of `into`, under the current deadline.
  awaitable<std::size_t> read(asio::mutable_buffer into, std::error_code& ec) {
    if (expired) {
      ec = asio::error::timed_out;
      co_return 0;
    }
    const std::size_t n = co_await asio::async_read(socket, into, asio::redirect_error(asio::use_awaitable, ec));
    if (expired) ec = asio::error::timed_out;
    co_return n;
  }
  template <class Buffers>
  awaitable<void> write(Buffers buffers, std::error_code& ec) {  // by value: see refuse()
    if (expired) {
      ec = asio::error::timed_out;
      co_return;
    }
    co_await asio::async_write(socket, buffers, asio::redirect_error(asio::use_awaitable, ec));
    if (expired) ec = asio::error::timed_out;
  }
};

awaitable<void> Server::Impl::accept(Listener& l) {
  for (;;) {
    std::error_code ec;
    tcp::socket socket = co_await l.acceptor.async_accept(asio::redirect_error(asio::use_awaitable, ec));
    if (stopping || !l.acceptor.is_open()) co_return;
    if (ec) {
      // Out of descriptors or memory (EMFILE, ENFILE, ENOBUFS): pause rather than spin on the same error.
      asio::steady_timer pause(io, std::chrono::milliseconds(100));
      co_await pause.async_wait(asio::redirect_error(asio::use_awaitable, ec));
      continue;
    }
    socket.set_option(tcp::no_delay(true), ec);  // a reply is one write, but a client's pipelined requests are not
    const bool counted = l.open < limits.max_connections;
    if (!counted && l.refusing >= limits.max_connections) {  // refusing costs too: beyond twice the limit, close
      socket.close(ec);
      continue;
    }
    auto c = std::make_shared<Connection>(*this, l, std::move(socket), counted);
    if (counted)
      asio::co_spawn(io, serve(std::move(c)), asio::detached);
    else
      asio::co_spawn(io, refuse(std::move(c)), asio::detached);
  }
}

awaitable<void> Server::Impl::linger(Connection& c) {
  std::error_code ec;
  c.socket.shutdown(tcp::socket::shutdown_send, ec);
  c.deadline(linger_time);
  std::vector<char> sink(16u << 10);
  while (!ec) co_await c.read_some(asio::buffer(sink), ec);
  c.close();
}

awaitable<bool> Server::Impl::reply(Connection& c, const Request& request, const Response& response, bool keep_alive) {
  const bool head_only = request.method == "HEAD";
  const std::string head = fmt::format("HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\n{}\r\n",
                                       response.status, reason(response.status), response.content_type,
                                       response.body.size(), keep_alive ? "" : "Connection: close\r\n");
  std::array<asio::const_buffer, 2> buffers{asio::buffer(head),
                                            head_only ? asio::const_buffer() : asio::buffer(response.body)};
  std::error_code ec;
  c.deadline(limits.body_timeout);
  co_await c.write(buffers, ec);
  c.no_deadline();
  if (logger) logger(request, response);
  co_return !ec;
}

awaitable<void> Server::Impl::close_after_error(Connection& c, const Request& request, const Refusal& refusal) {
  const Response response = error_response(request.path.empty() ? "http" : request.path, refusal);
  if (co_await reply(c, request, response, false)) co_await linger(c);
}

awaitable<void> Server::Impl::refuse(std::shared_ptr<Connection> c) {
  Refusal r{503, "too_many_connections",
            fmt::format("the server serves {} connections at once (--max-connections); try again later",
                        limits.max_connections)};
  const Request none;  // named: g++ 12 miscompiles a temporary inside a co_await expression (a double free)
  co_await close_after_error(*c, none, r);
}

Response Server::Impl::call(const Listener& l, const Request& request) const {
  try {
    return l.handler(request);
  } catch (const std::exception& e) {
    return error_response(request.path, Refusal{500, "simulator_error", e.what()});
  } catch (...) {
    return error_response(request.path, Refusal{500, "simulator_error", "unknown exception"});
  }
}

awaitable<Response> Server::Impl::handle(Listener& l, const Request& request) {
  // On a worker. Named before co_spawn (g++ 12 mishandles a lambda written inside the co_await); the request stays
  // in the connection's frame, which waits here.
  auto work = [&l, &request, this]() -> awaitable<Response> { co_return call(l, request); };
  co_return co_await asio::co_spawn(l.pool, std::move(work), asio::use_awaitable);
}

awaitable<void> Server::Impl::serve(std::shared_ptr<Connection> c) {
  std::string in;  // bytes received and not yet consumed (a pipelined request's bytes stay here)
  while (!stopping) {
    // The header: one deadline for all of it.
    c->deadline(limits.header_timeout);
    std::size_t head_size = 0, scan = 0, line_start = 0;
    int lines = 0;
    std::optional<Refusal> refused;
    for (;;) {
      for (;;) {  // the lines received so far
        const auto pos = in.find("\r\n", scan);
        if (pos == std::string::npos) {
          scan = in.empty() ? 0 : in.size() - 1;
          break;
        }
        if (pos == line_start && lines > 0) {
          head_size = pos + 2;
          break;
        }
        ++lines;
        line_start = scan = pos + 2;
        if (lines > limits.max_header_lines + 1) break;
      }
      if (lines > limits.max_header_lines + 1) {
        refused = Refusal{431, "header_too_large",
                          fmt::format("the request has more than {} header fields", limits.max_header_lines)};
        break;
      }
      if (head_size > limits.max_header_bytes || (head_size == 0 && in.size() > limits.max_header_bytes)) {
        refused = Refusal{431, "header_too_large",
                          fmt::format("the request's header is larger than {} bytes", limits.max_header_bytes)};
        break;
      }
      if (head_size > 0) break;
      const std::size_t have = in.size(), chunk = 16u << 10;
      in.resize(have + chunk);
      std::error_code ec;
      const std::size_t n = co_await c->read_some(asio::buffer(in.data() + have, chunk), ec);
      in.resize(have + n);
      if (ec == asio::error::timed_out && !in.empty() && !stopping) {
        refused =
            Refusal{408, "timeout",
                    fmt::format("the request's header did not arrive within {} ms", limits.header_timeout.count())};
        break;
      }
      if (ec) co_return;  // closed, reset, stopped, or an idle keep-alive connection that timed out: nothing to say
    }
    Head head;
    if (!refused) refused = parse_head(std::string_view(in).substr(0, head_size - 2), limits, head);
    if (refused) {
      co_await close_after_error(*c, head.request, *refused);
      co_return;
    }
    in.erase(0, head_size);

    // The body: one deadline for all of it; it grows as it arrives (a declared length costs nothing by itself).
    std::string& body = head.request.body;
    if (head.content_length > 0) {
      c->deadline(limits.body_timeout);
      std::error_code ec;
      if (head.expect_continue && in.empty()) {
        const std::string_view go = "HTTP/1.1 100 Continue\r\n\r\n";
        co_await c->write(asio::buffer(go), ec);
      }
      const std::size_t first = std::min(in.size(), head.content_length);
      body.assign(in, 0, first);
      in.erase(0, first);
      while (!ec && body.size() < head.content_length) {  // in pieces that double, each read in full
        const std::size_t have = body.size();
        const std::size_t chunk = std::min(head.content_length - have, std::max<std::size_t>(have, 64u << 10));
        body.resize(have + chunk);
        const std::size_t n = co_await c->read(asio::buffer(body.data() + have, chunk), ec);
        body.resize(have + n);
      }
      if (ec == asio::error::timed_out && !stopping) {
        const Refusal late{408, "timeout",
                           fmt::format("the request's body ({} bytes) did not arrive within {} ms", head.content_length,
                                       limits.body_timeout.count())};
        co_await close_after_error(*c, head.request, late);
      }
      if (ec) co_return;
    }
    c->no_deadline();
    if (stopping) co_return;

    const Response response = co_await handle(c->listener, head.request);
    if (stopping) co_return;
    if (!co_await reply(*c, head.request, response, head.keep_alive)) co_return;
    if (!head.keep_alive) {
      co_await linger(*c);
      co_return;
    }
  }
}

Server::Server(Limits limits, ErrorBody error_body, Logger logger)
    : impl_(std::make_unique<Impl>(limits, std::move(error_body), std::move(logger))) {}

Server::~Server() { stop(); }

result<int> Server::listen(const std::string& host, int port, Handler handler, int threads, std::string_view what) {
  std::error_code ec;
  tcp::resolver resolver(impl_->io);
  const auto found = resolver.resolve(host, std::to_string(port), tcp::resolver::passive, ec);
  if (ec || found.empty())
    return fail(errc::invalid_input,
                fmt::format("serve-world: cannot listen on {} ({}): {}", host, what, ec ? ec.message() : "no address"));
  const tcp::endpoint endpoint = found.begin()->endpoint();
  auto l = std::make_unique<Listener>(impl_->io, std::move(handler), threads, std::string(what));
  const auto failed = [&](std::string_view step) {
    return fail(errc::unavailable,
                fmt::format("serve-world: cannot listen on {}:{} ({}): {} {}", host, port, what, step, ec.message()));
  };
  l->acceptor.open(endpoint.protocol(), ec);
  if (ec) return failed("socket:");
  // SO_REUSEADDR (a restart need not wait for TIME_WAIT) but not SO_REUSEPORT: a port another server listens on
  // is refused instead of shared.
  l->acceptor.set_option(tcp::acceptor::reuse_address(true), ec);
  if (ec) return failed("SO_REUSEADDR:");
  l->acceptor.bind(endpoint, ec);
  if (ec == asio::error::address_in_use)
    return fail(
        errc::unavailable,
        fmt::format("serve-world: port {} is in use ({} on {}): is another server running there?", port, what, host));
  if (ec) return failed("bind:");
  l->acceptor.listen(impl_->limits.max_connections, ec);  // the backlog holds what the limit would accept
  if (ec) return failed("listen:");
  const int bound = l->acceptor.local_endpoint(ec).port();
  if (ec) return failed("getsockname:");
  impl_->listeners.push_back(std::move(l));
  return bound;
}

void Server::start() {
  Impl& s = *impl_;
  if (s.started) return;
  s.started = true;
  for (auto& l : s.listeners) asio::co_spawn(s.io, s.accept(*l), asio::detached);
  s.thread = std::thread([&s] { s.io.run(); });
}

void Server::stop() {
  Impl& s = *impl_;
  if (s.stopped) return;
  s.stopped = true;
  const auto close_all = [&s] {
    s.stopping = true;
    std::error_code ignored;
    for (auto& l : s.listeners) l->acceptor.close(ignored);
    for (Connection* c : s.connections) c->close();
  };
  if (s.started) {
    std::promise<void> closed;
    asio::post(s.io, [&] {
      close_all();
      closed.set_value();
    });
    closed.get_future().wait();
  } else {
    close_all();
  }
  for (auto& l : s.listeners) l->pool.join();  // requests already handed over finish; their replies go nowhere
  s.work.reset();
  if (s.thread.joinable()) s.thread.join();  // the io context runs out of work once every connection has ended
}

}  // namespace spotter::simservice::http
