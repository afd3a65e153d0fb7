#pragma once
// A loopback HTTP/1.1 test server on an ephemeral port of 127.0.0.1, for the transport and client tests. One
// thread accepts, one thread per connection serves it (keep-alive). The handler decides each reply, including
// faults: a reply held back until the test releases it (a slow server, without sleeping), a reply cut off
// mid-body, a connection reset, a body sent in pieces.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace spotter::testing {

struct ServerRequest {
  std::string method, target, body;
  std::vector<std::pair<std::string, std::string>> headers;  // names in lower case
  std::string header(const std::string& name) const {
    for (const auto& [n, v] : headers)
      if (n == name) return v;
    return {};
  }
};

/// Holds replies back until the test releases it: a server that is slow exactly as long as the test needs
/// (until the client has timed out or cancelled), with no sleep anywhere. The server releases it when it stops.
class Gate {
 public:
  void release() {
    {
      std::lock_guard lock(mutex_);
      open_ = true;
    }
    opened_.notify_all();
  }
  void wait() {
    std::unique_lock lock(mutex_);
    ++waiting_;
    opened_.wait(lock, [&] { return open_; });
  }
  int waiting() const {
    std::lock_guard lock(mutex_);
    return waiting_;
  }

 private:
  mutable std::mutex mutex_;
  std::condition_variable opened_;
  bool open_ = false;
  int waiting_ = 0;
};

struct ServerReply {
  int status = 200;
  std::vector<std::pair<std::string, std::string>> headers{{"content-type", "application/json"}};
  std::string body;
  // Faults.
  std::shared_ptr<Gate> hold;                  // the reply waits until this gate is released
  std::size_t cut_after_bytes = 0;             // >0: send this much of the body, then close (truncated)
  bool reset = false;                          // close with RST after the head and part of the body
  bool in_pieces = false;                      // send the body in 4 separate writes
  std::chrono::milliseconds byte_interval{0};  // >0: the head at once, then the body one byte per interval
};

class LoopbackServer {
 public:
  using Handler = std::function<ServerReply(const ServerRequest&)>;
  explicit LoopbackServer(Handler handler) : handler_(std::move(handler)) {
    listener_ = ::socket(AF_INET, SOCK_STREAM, 0);
    int one = 1;
    ::setsockopt(listener_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    address.sin_port = 0;  // ephemeral
    ::bind(listener_, reinterpret_cast<sockaddr*>(&address), sizeof address);
    ::listen(listener_, 128);
    socklen_t length = sizeof address;
    ::getsockname(listener_, reinterpret_cast<sockaddr*>(&address), &length);
    port_ = ntohs(address.sin_port);
    acceptor_ = std::thread([this] { accept_loop(); });
  }
  ~LoopbackServer() {
    stopping_ = true;
    {
      std::lock_guard lock(mutex_);
      for (auto& gate : gates_) gate->release();  // nothing stays held once the test is over
    }
    ::shutdown(listener_, SHUT_RDWR);
    ::close(listener_);
    acceptor_.join();
    {
      std::lock_guard lock(mutex_);
      for (int fd : open_) ::shutdown(fd, SHUT_RDWR);
    }
    for (auto& t : workers_) t.join();
  }
  LoopbackServer(const LoopbackServer&) = delete;
  LoopbackServer& operator=(const LoopbackServer&) = delete;

  std::string url(const std::string& path = "") const { return "http://127.0.0.1:" + std::to_string(port_) + path; }
  int requests() const { return requests_.load(); }
  int connections() const { return connections_.load(); }
  std::vector<ServerRequest> received() const {
    std::lock_guard lock(mutex_);
    return received_;
  }

 private:
  void accept_loop() {
    while (!stopping_) {
      const int fd = ::accept(listener_, nullptr, nullptr);
      if (fd < 0) return;
      int one = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
      ++connections_;
      std::lock_guard lock(mutex_);
      open_.push_back(fd);
      workers_.emplace_back([this, fd] { serve(fd); });
    }
  }

  static bool send_all(int fd, const char* data, std::size_t n) {
    while (n > 0) {
      const ssize_t sent = ::send(fd, data, n, MSG_NOSIGNAL);
      if (sent <= 0) return false;
      data += sent;
      n -= static_cast<std::size_t>(sent);
    }
    return true;
  }

  void serve(int fd) {
    std::string buffer;
    char chunk[65536];
    for (;;) {
      std::size_t head_end;
      while ((head_end = buffer.find("\r\n\r\n")) == std::string::npos) {
        const ssize_t n = ::recv(fd, chunk, sizeof chunk, 0);
        if (n <= 0) return finish(fd);
        buffer.append(chunk, static_cast<std::size_t>(n));
      }
      ServerRequest request;
      const std::string head = buffer.substr(0, head_end);
      std::size_t line_end = head.find("\r\n");
      const std::string first = head.substr(0, line_end);
      request.method = first.substr(0, first.find(' '));
      request.target = first.substr(first.find(' ') + 1, first.rfind(' ') - first.find(' ') - 1);
      std::size_t content_length = 0;
      while (line_end != std::string::npos && line_end < head.size()) {
        const std::size_t next = head.find("\r\n", line_end + 2);
        const std::string line =
            head.substr(line_end + 2, next == std::string::npos ? std::string::npos : next - line_end - 2);
        line_end = next;
        const auto colon = line.find(':');
        if (colon == std::string::npos) continue;
        std::string name = line.substr(0, colon);
        for (auto& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
        std::string value = line.substr(colon + 1);
        while (!value.empty() && value.front() == ' ') value.erase(0, 1);
        if (name == "content-length") content_length = std::stoul(value);
        request.headers.emplace_back(std::move(name), std::move(value));
      }
      buffer.erase(0, head_end + 4);
      while (buffer.size() < content_length) {
        const ssize_t n = ::recv(fd, chunk, sizeof chunk, 0);
        if (n <= 0) return finish(fd);
        buffer.append(chunk, static_cast<std::size_t>(n));
      }
      request.body = buffer.substr(0, content_length);
      buffer.erase(0, content_length);
      ++requests_;
      {
        std::lock_guard lock(mutex_);
        received_.push_back(request);
      }
      const ServerReply reply = handler_(request);
      if (reply.hold) {
        {
          std::lock_guard lock(mutex_);
          gates_.push_back(reply.hold);
          if (stopping_) reply.hold->release();
        }
        reply.hold->wait();
      }
      std::string out = "HTTP/1.1 " + std::to_string(reply.status) + " X\r\n";
      for (const auto& [n, v] : reply.headers) out += n + ": " + v + "\r\n";
      out += "content-length: " + std::to_string(reply.body.size()) + "\r\n\r\n";
      if (reply.reset) {
        out += reply.body.substr(0, reply.body.size() / 2);
        send_all(fd, out.data(), out.size());
        linger hard{1, 0};  // close with RST
        ::setsockopt(fd, SOL_SOCKET, SO_LINGER, &hard, sizeof hard);
        return finish(fd);
      }
      if (reply.cut_after_bytes > 0) {
        out += reply.body.substr(0, reply.cut_after_bytes);
        send_all(fd, out.data(), out.size());
        return finish(fd);
      }
      if (reply.byte_interval.count() > 0) {  // a peer that trickles: the pause is its behaviour, not the test's
        send_all(fd, out.data(), out.size());
        for (char c : reply.body) {
          std::this_thread::sleep_for(reply.byte_interval);
          if (!send_all(fd, &c, 1)) return finish(fd);
        }
        continue;
      }
      if (reply.in_pieces) {
        send_all(fd, out.data(), out.size());
        const std::size_t piece = reply.body.size() / 4 + 1;
        for (std::size_t at = 0; at < reply.body.size(); at += piece)
          if (!send_all(fd, reply.body.data() + at, std::min(piece, reply.body.size() - at))) return finish(fd);
        continue;
      }
      out += reply.body;
      if (!send_all(fd, out.data(), out.size())) return finish(fd);
    }
  }

  void finish(int fd) {
    std::lock_guard lock(mutex_);
    ::close(fd);
    std::erase(open_, fd);
  }

  Handler handler_;
  int listener_ = -1;
  int port_ = 0;
  std::atomic<bool> stopping_{false};
  std::atomic<int> requests_{0}, connections_{0};
  mutable std::mutex mutex_;
  std::vector<int> open_;
  std::vector<ServerRequest> received_;
  std::vector<std::shared_ptr<Gate>> gates_;
  std::thread acceptor_;
  std::vector<std::thread> workers_;
};

}  // namespace spotter::testing
