// libcurl multi driven by Asio: curl tells which sockets to watch (CURLMOPT_SOCKETFUNCTION) and when to time
// out (CURLMOPT_TIMERFUNCTION); Asio waits and calls curl_multi_socket_action. Curl is never called from inside
// a curl callback (Debian's 7.88 refuses that): the callbacks only arm Asio waits and timers.
#include "spotter/transport/http.hpp"

#include "spotter/transport/header_text.hpp"
#include "spotter/transport/url.hpp"

#include <curl/curl.h>
#include <fmt/format.h>

#include <algorithm>
#include <asio/posix/stream_descriptor.hpp>
#include <asio/redirect_error.hpp>
#include <asio/steady_timer.hpp>
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>
#include <cctype>
#include <charconv>
#include <cstdlib>
#include <mutex>
#include <unordered_map>

namespace spotter::transport {
namespace {

void global_init() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

/// A header line as curl hands it over, without its line end and the whitespace around it.
std::string trim(std::string_view s) {
  while (!s.empty() && (s.back() == '\r' || s.back() == '\n')) s.remove_suffix(1);
  return std::string(trim_ows(s));
}

// The environment's no_proxy list plus loopback: tests and local servers never go through a proxy.
std::string no_proxy_list() {
  std::string list = "localhost,127.0.0.1,::1";
  for (const char* name : {"no_proxy", "NO_PROXY"})
    if (const char* v = std::getenv(name); v != nullptr && *v != '\0') {
      list += ',';
      list += v;
      break;
    }
  return list;
}

}  // namespace

// A response's header lines: enough for any real server, small beside the body limit.
constexpr std::size_t max_header_bytes = 256u << 10;
constexpr std::size_t max_header_lines = 500;

struct HttpClient::Impl : std::enable_shared_from_this<Impl> {
  struct Transfer {
    explicit Transfer(const asio::any_io_executor& ex)
        : signal(ex, asio::steady_timer::time_point::max()), stall_timer(ex) {}
    CURL* easy = nullptr;
    curl_slist* header_list = nullptr;
    HttpRequest request;
    HttpResponse response;
    std::size_t limit = 0;
    bool too_large = false;          // the body, declared or received, is over the limit
    std::size_t header_bytes = 0;    // of the response's header lines, all together
    bool headers_too_large = false;  // over max_header_bytes or max_header_lines
    std::size_t header_lines = 0;
    std::chrono::steady_clock::time_point last_byte;  // sent or received: the stall detector's clock
    curl_off_t seen_down = 0, seen_up = 0;            // the progress callback's last counts
    char error[CURL_ERROR_SIZE] = {};
    std::optional<result<HttpResponse>> outcome;
    asio::steady_timer signal;  // cancelled when the outcome is set
    asio::steady_timer stall_timer;
  };
  struct Socket {
    explicit Socket(asio::posix::stream_descriptor d) : descriptor(std::move(d)) {}
    asio::posix::stream_descriptor descriptor;
    int what = 0;
    bool read_armed = false;
    bool write_armed = false;
  };

  Impl(asio::any_io_executor ex, HttpOptions o) : executor(std::move(ex)), options(o), timer(executor) {
    global_init();
    multi = curl_multi_init();
    curl_multi_setopt(multi, CURLMOPT_SOCKETFUNCTION, &Impl::on_socket);
    curl_multi_setopt(multi, CURLMOPT_SOCKETDATA, this);
    curl_multi_setopt(multi, CURLMOPT_TIMERFUNCTION, &Impl::on_timer);
    curl_multi_setopt(multi, CURLMOPT_TIMERDATA, this);
  }
  ~Impl() {
    for (auto& [easy, transfer] : transfers) release(*transfer);
    for (auto& [fd, socket] : sockets) socket->descriptor.release();  // curl owns the descriptors
    curl_multi_cleanup(multi);
  }

  void release(Transfer& t) {
    if (t.easy == nullptr) return;
    curl_multi_remove_handle(multi, t.easy);
    curl_easy_cleanup(t.easy);
    curl_slist_free_all(t.header_list);
    t.easy = nullptr;
    t.header_list = nullptr;
  }

  void finish(const std::shared_ptr<Transfer>& t, result<HttpResponse> outcome) {
    transfers.erase(t->easy);
    release(*t);
    t->outcome = std::move(outcome);
    t->stall_timer.cancel();
    t->signal.cancel();
  }

  // --- curl callbacks: no curl calls in here ---
  static int on_socket(CURL*, curl_socket_t fd, int what, void* self_ptr, void*) {
    auto* self = static_cast<Impl*>(self_ptr);
    if (what == CURL_POLL_REMOVE) {
      if (auto it = self->sockets.find(fd); it != self->sockets.end()) {
        it->second->what = 0;
        it->second->descriptor.release();  // cancels the pending waits; curl closes the descriptor
        self->sockets.erase(it);
      }
      return 0;
    }
    auto& socket = self->sockets[fd];
    if (!socket) socket = std::make_shared<Socket>(asio::posix::stream_descriptor(self->executor, fd));
    socket->what = what;
    self->arm(fd, socket);
    return 0;
  }
  static int on_timer(CURLM*, long timeout_ms, void* self_ptr) {
    auto* self = static_cast<Impl*>(self_ptr);
    if (timeout_ms < 0) {
      self->timer.cancel();
      return 0;
    }
    self->timer.expires_after(std::chrono::milliseconds(timeout_ms));
    self->timer.async_wait([weak = self->weak_from_this()](const asio::error_code& ec) {
      if (ec) return;
      if (auto me = weak.lock()) me->act(CURL_SOCKET_TIMEOUT, 0);
    });
    return 0;
  }
  static std::size_t on_body(char* data, std::size_t size, std::size_t count, void* transfer_ptr) {
    auto* t = static_cast<Transfer*>(transfer_ptr);
    const std::size_t n = size * count;
    t->last_byte = std::chrono::steady_clock::now();
    std::string& body = t->response.body;
    if (body.size() + n > t->limit) {
      t->too_large = true;
      return 0;  // aborts the transfer (CURLE_WRITE_ERROR)
    }
    // Grow by doubling but never past the limit: a reply at the limit costs the limit, not twice it.
    if (body.size() + n > body.capacity())
      body.reserve(std::min(t->limit, std::max(body.size() + n, 2 * body.capacity())));
    body.append(data, n);
    return n;
  }
  static std::size_t on_header(char* data, std::size_t size, std::size_t count, void* transfer_ptr) {
    auto* t = static_cast<Transfer*>(transfer_ptr);
    const std::string_view line(data, size * count);
    t->last_byte = std::chrono::steady_clock::now();
    if (line.rfind("HTTP/", 0) == 0) {  // a new response (after 100 or a redirect)
      t->response.headers.clear();
      t->header_bytes = t->header_lines = 0;
    }
    t->header_bytes += line.size();
    if (t->header_bytes > max_header_bytes || ++t->header_lines > max_header_lines) {
      t->headers_too_large = true;
      return 0;  // aborts the transfer
    }
    if (const auto colon = line.find(':'); colon != std::string_view::npos) {
      auto& [name, value] =
          t->response.headers.emplace_back(ascii_lower(trim(line.substr(0, colon))), trim(line.substr(colon + 1)));
      // A declared body over the limit is refused now, not after the deadline has run out reading it. A length
      // that is not a number is left to curl, which refuses it.
      if (name == "content-length") {
        std::size_t declared = 0;
        const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), declared);
        if (ec == std::errc::result_out_of_range || (ec == std::errc{} && declared > t->limit)) {
          t->too_large = true;
          return 0;
        }
        if (ec == std::errc{} && end == value.data() + value.size()) t->response.body.reserve(declared);
      }
    }
    return size * count;
  }
  // Any byte moved either way is progress: an upload that takes long is not a stall.
  static int on_progress(void* transfer_ptr, curl_off_t, curl_off_t down, curl_off_t, curl_off_t up) {
    auto* t = static_cast<Transfer*>(transfer_ptr);
    if (down != t->seen_down || up != t->seen_up) {
      t->seen_down = down;
      t->seen_up = up;
      t->last_byte = std::chrono::steady_clock::now();
    }
    return 0;
  }
  static int on_sockopt(void* self_ptr, curl_socket_t, curlsocktype purpose) {
    if (purpose == CURLSOCKTYPE_IPCXN) ++static_cast<Impl*>(self_ptr)->opened;
    return CURL_SOCKOPT_OK;
  }

  // --- Asio side ---
  void arm(curl_socket_t fd, const std::shared_ptr<Socket>& socket) {
    const auto wait = [this, fd, socket](asio::posix::descriptor_base::wait_type type, bool& armed, int select) {
      armed = true;
      socket->descriptor.async_wait(type,
                                    [weak = weak_from_this(), fd, socket, &armed, select](const asio::error_code& ec) {
                                      armed = false;
                                      auto me = weak.lock();
                                      if (!me || ec) return;
                                      auto it = me->sockets.find(fd);
                                      if (it == me->sockets.end() || it->second != socket)
                                        return;  // removed, or the fd number was reused
                                      me->act(fd, select);
                                      it = me->sockets.find(fd);
                                      if (it != me->sockets.end() && it->second == socket) me->arm(fd, socket);
                                    });
    };
    if ((socket->what & CURL_POLL_IN) && !socket->read_armed)
      wait(asio::posix::descriptor_base::wait_read, socket->read_armed, CURL_CSELECT_IN);
    if ((socket->what & CURL_POLL_OUT) && !socket->write_armed)
      wait(asio::posix::descriptor_base::wait_write, socket->write_armed, CURL_CSELECT_OUT);
  }

  void act(curl_socket_t fd, int select) {
    int running = 0;
    curl_multi_socket_action(multi, fd, select, &running);
    CURLMsg* message = nullptr;
    int left = 0;
    while ((message = curl_multi_info_read(multi, &left)) != nullptr) {
      if (message->msg != CURLMSG_DONE) continue;
      const CURLcode code = message->data.result;  // copy before the handle goes
      CURL* easy = message->easy_handle;
      auto it = transfers.find(easy);
      if (it == transfers.end()) continue;
      auto t = it->second;
      if (code == CURLE_OK) {
        curl_easy_getinfo(easy, CURLINFO_RESPONSE_CODE, &t->response.status);
        finish(t, std::move(t->response));
        continue;
      }
      const std::string where = fmt::format("{} {}", t->request.method, redact_url(t->request.url));
      // An oversized reply is the server's fault and the same again on a retry: invalid, not unavailable.
      if (t->too_large)
        finish(t, fail(errc::invalid_reply, fmt::format("{}: the response is larger than {} bytes", where, t->limit)));
      else if (t->headers_too_large || code == CURLE_OUT_OF_MEMORY)  // curl's own limit: 100 KB a header line
        finish(t, fail(errc::invalid_reply,
                       fmt::format("{}: the response's headers are over the limit ({} bytes, {} lines, or curl's "
                                   "100 KB for one line)",
                                   where, max_header_bytes, max_header_lines)));
      else if (code == CURLE_OPERATION_TIMEDOUT)
        finish(t, fail(errc::timeout,
                       fmt::format("{}: no complete response within {} ms", where,
                                   std::chrono::duration_cast<std::chrono::milliseconds>(t->request.timeout).count())));
      else
        finish(t, fail(errc::unavailable, fmt::format("{}: {} ({})", where, curl_easy_strerror(code),
                                                      t->error[0] != '\0' ? t->error : "no detail")));
    }
  }

  result<std::shared_ptr<Transfer>> start(HttpRequest request) {
    auto t = std::make_shared<Transfer>(executor);
    t->request = std::move(request);
    t->limit = options.max_response_bytes;
    CURL* easy = curl_easy_init();
    if (easy == nullptr) return fail(errc::unavailable, "curl_easy_init failed");
    t->easy = easy;
    const HttpRequest& r = t->request;
    curl_easy_setopt(easy, CURLOPT_URL, r.url.c_str());
    curl_easy_setopt(easy, CURLOPT_PRIVATE, t.get());
    curl_easy_setopt(easy, CURLOPT_NOSIGNAL, 1L);
    curl_easy_setopt(easy, CURLOPT_ERRORBUFFER, t->error);
    curl_easy_setopt(easy, CURLOPT_WRITEFUNCTION, &Impl::on_body);
    curl_easy_setopt(easy, CURLOPT_WRITEDATA, t.get());
    curl_easy_setopt(easy, CURLOPT_HEADERFUNCTION, &Impl::on_header);
    curl_easy_setopt(easy, CURLOPT_HEADERDATA, t.get());
    curl_easy_setopt(easy, CURLOPT_SOCKOPTFUNCTION, &Impl::on_sockopt);
    curl_easy_setopt(easy, CURLOPT_SOCKOPTDATA, this);
    curl_easy_setopt(easy, CURLOPT_TCP_NODELAY, 1L);
    curl_easy_setopt(easy, CURLOPT_TIMEOUT_MS,
                     static_cast<long>(std::chrono::duration_cast<std::chrono::milliseconds>(r.timeout).count()));
    curl_easy_setopt(
        easy, CURLOPT_CONNECTTIMEOUT_MS,
        static_cast<long>(std::chrono::duration_cast<std::chrono::milliseconds>(options.connect_timeout).count()));
    curl_easy_setopt(easy, CURLOPT_XFERINFOFUNCTION, &Impl::on_progress);
    curl_easy_setopt(easy, CURLOPT_XFERINFODATA, t.get());
    curl_easy_setopt(easy, CURLOPT_NOPROGRESS, 0L);
    curl_easy_setopt(easy, CURLOPT_SSL_VERIFYPEER, options.verify_tls ? 1L : 0L);
    curl_easy_setopt(easy, CURLOPT_SSL_VERIFYHOST, options.verify_tls ? 2L : 0L);
    curl_easy_setopt(easy, CURLOPT_NOPROXY, no_proxy.c_str());
    curl_easy_setopt(easy, CURLOPT_PROTOCOLS_STR, "http,https");
    if (r.method == "POST") {
      curl_easy_setopt(easy, CURLOPT_POST, 1L);
      curl_easy_setopt(easy, CURLOPT_POSTFIELDS, r.body.data());  // not copied: the transfer keeps the body
      curl_easy_setopt(easy, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(r.body.size()));
    } else if (r.method != "GET") {
      curl_easy_setopt(easy, CURLOPT_CUSTOMREQUEST, r.method.c_str());
    }
    for (const auto& [name, value] : r.headers)
      t->header_list = curl_slist_append(t->header_list, fmt::format("{}: {}", name, value).c_str());
    t->header_list = curl_slist_append(t->header_list, "Expect:");  // no 100-continue round trip
    curl_easy_setopt(easy, CURLOPT_HTTPHEADER, t->header_list);
    transfers.emplace(easy, t);
    if (curl_multi_add_handle(multi, easy) != CURLM_OK) {
      transfers.erase(easy);
      release(*t);
      return fail(errc::unavailable, "curl_multi_add_handle failed");
    }
    t->last_byte = std::chrono::steady_clock::now();
    if (options.stall_after > duration::zero()) watch_stall(t);
    return t;
  }

  // The stall detector, on the clock: no byte sent or received for stall_after ends the transfer. (curl's
  // low-speed limit is an average over its window: it aborts a live 1 byte/s reply and fires late on silence.)
  void watch_stall(const std::shared_ptr<Transfer>& t) {
    const auto stall = std::chrono::duration_cast<std::chrono::steady_clock::duration>(options.stall_after);
    t->stall_timer.expires_at(t->last_byte + stall);
    t->stall_timer.async_wait(
        [weak = weak_from_this(), weak_t = std::weak_ptr<Transfer>(t), stall](const asio::error_code& ec) {
          auto me = weak.lock();
          auto t = weak_t.lock();
          if (ec || !me || !t || t->outcome) return;
          if (std::chrono::steady_clock::now() - t->last_byte < stall) return me->watch_stall(t);  // bytes came
          const std::string where = fmt::format("{} {}", t->request.method, redact_url(t->request.url));
          me->finish(t, fail(errc::timeout, fmt::format("{}: stalled: no byte arrived for {:g} s", where,
                                                        std::chrono::duration<double>(stall).count())));
        });
  }

  asio::any_io_executor executor;
  HttpOptions options;
  std::string no_proxy = no_proxy_list();
  CURLM* multi = nullptr;
  asio::steady_timer timer;
  std::unordered_map<curl_socket_t, std::shared_ptr<Socket>> sockets;
  std::unordered_map<CURL*, std::shared_ptr<Transfer>> transfers;
  std::size_t opened = 0;
};

HttpClient::HttpClient(asio::any_io_executor executor, HttpOptions options)
    : impl_(std::make_shared<Impl>(std::move(executor), options)) {}

HttpClient::~HttpClient() {
  for (auto& [easy, transfer] : std::unordered_map(impl_->transfers))
    impl_->finish(transfer, fail(errc::cancelled, "the HTTP client was destroyed"));
}

task<result<HttpResponse>> HttpClient::send(HttpRequest request) {
  auto started = impl_->start(std::move(request));
  if (!started) co_return unexpected{started.error()};
  auto transfer = std::move(*started);
  while (!transfer->outcome) {
    asio::error_code ec;
    co_await transfer->signal.async_wait(asio::redirect_error(asio::use_awaitable, ec));
    // Cancelled through Asio's per-operation cancellation (a bound cancellation slot, an || race): abandon it.
    if (!transfer->outcome &&
        (co_await asio::this_coro::cancellation_state).cancelled() != asio::cancellation_type::none)
      impl_->finish(transfer, fail(errc::cancelled, fmt::format("{} {}: cancelled", transfer->request.method,
                                                                redact_url(transfer->request.url))));
  }
  co_return std::move(*transfer->outcome);
}

void HttpClient::cancel_all() {
  for (auto& [easy, transfer] : std::unordered_map(impl_->transfers))
    impl_->finish(transfer, fail(errc::cancelled, "the request was cancelled"));
}

std::size_t HttpClient::in_flight() const noexcept { return impl_->transfers.size(); }
std::size_t HttpClient::connections_opened() const noexcept { return impl_->opened; }

}  // namespace spotter::transport
