// libcurl multi driven by Asio: curl tells which sockets to watch (CURLMOPT_SOCKETFUNCTION) and when to time
// out (CURLMOPT_TIMERFUNCTION); Asio waits and calls curl_multi_socket_action. Curl is never called from inside
// a curl callback (Debian's 7.88 refuses that): the callbacks only arm Asio waits and timers.
#include "spotter/backends/vlm/http.hpp"

#include "spotter/backends/vlm/url.hpp"

#include <curl/curl.h>
#include <fmt/format.h>

#include <algorithm>
#include <asio/posix/stream_descriptor.hpp>
#include <asio/redirect_error.hpp>
#include <asio/steady_timer.hpp>
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>
#include <cctype>
#include <cstdlib>
#include <mutex>
#include <unordered_map>

namespace spotter::vlm {
namespace {

void global_init() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (auto& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

std::string trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r' || s.back() == '\n'))
    s.remove_suffix(1);
  return std::string(s);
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

struct HttpClient::Impl : std::enable_shared_from_this<Impl> {
  struct Transfer {
    explicit Transfer(const asio::any_io_executor& ex) : signal(ex, asio::steady_timer::time_point::max()) {}
    CURL* easy = nullptr;
    curl_slist* header_list = nullptr;
    HttpRequest request;
    HttpResponse response;
    std::size_t limit = 0;
    bool too_large = false;
    char error[CURL_ERROR_SIZE] = {};
    std::optional<result<HttpResponse>> outcome;
    asio::steady_timer signal;  // cancelled when the outcome is set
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
    if (t->response.body.size() + n > t->limit) {
      t->too_large = true;
      return 0;  // aborts the transfer (CURLE_WRITE_ERROR)
    }
    t->response.body.append(data, n);
    return n;
  }
  static std::size_t on_header(char* data, std::size_t size, std::size_t count, void* transfer_ptr) {
    auto* t = static_cast<Transfer*>(transfer_ptr);
    const std::string_view line(data, size * count);
    if (line.rfind("HTTP/", 0) == 0) t->response.headers.clear();  // a new response (after 100 or a redirect)
    if (const auto colon = line.find(':'); colon != std::string_view::npos)
      t->response.headers.emplace_back(lower(trim(line.substr(0, colon))), trim(line.substr(colon + 1)));
    return size * count;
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
      if (t->too_large)
        finish(t, fail(errc::unavailable, fmt::format("{}: the response is larger than {} bytes", where, t->limit)));
      else if (code == CURLE_OPERATION_TIMEDOUT &&
               std::string_view(t->error).find("too slow") != std::string_view::npos)
        finish(t, fail(errc::timeout,
                       fmt::format("{}: stalled: no byte arrived for {} s", where,
                                   std::chrono::duration_cast<std::chrono::seconds>(options.stall_after).count())));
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
    if (options.stall_after >= std::chrono::seconds(1)) {  // the stall detector: less than 1 byte/s for that long
      curl_easy_setopt(easy, CURLOPT_LOW_SPEED_LIMIT, 1L);
      curl_easy_setopt(
          easy, CURLOPT_LOW_SPEED_TIME,
          static_cast<long>(std::chrono::duration_cast<std::chrono::seconds>(options.stall_after).count()));
    }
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
    return t;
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
  if (!started) co_return unexpected{started.error_value()};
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

}  // namespace spotter::vlm
