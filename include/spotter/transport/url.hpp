#pragma once
// URLs of model servers: one redaction used by every layer that prints or traces a URL (credentials and query
// strings never leave the process), the check of a configured base URL, and the plain-http warning for a key.
#include <fmt/format.h>

#include <optional>
#include <string>
#include <string_view>

#include "spotter/core/error.hpp"

namespace spotter::transport {

/// A URL fit to print: `user:pass@` becomes `***@`, a query string `?***`, a fragment is dropped.
inline std::string redact_url(std::string_view url) {
  std::string out;
  std::string_view rest = url;
  if (const auto scheme = url.find("://"); scheme != std::string_view::npos) {
    out = std::string(url.substr(0, scheme + 3));
    rest = url.substr(scheme + 3);
    const auto authority_end = rest.find_first_of("/?#");
    const auto at = rest.substr(0, authority_end).rfind('@');
    if (at != std::string_view::npos) {
      out += "***@";
      rest.remove_prefix(at + 1);
    }
  }
  const auto fragment = rest.find('#');
  rest = rest.substr(0, fragment);
  const auto query = rest.find('?');
  out += rest.substr(0, query);
  if (query != std::string_view::npos) out += "?***";
  return out;
}

/// The host of an http(s) URL, without port, credentials or IPv6 brackets ("" when there is none).
inline std::string url_host(std::string_view url) {
  const auto scheme = url.find("://");
  if (scheme == std::string_view::npos) return {};
  std::string_view authority = url.substr(scheme + 3);
  authority = authority.substr(0, authority.find_first_of("/?#"));
  if (const auto at = authority.rfind('@'); at != std::string_view::npos) authority.remove_prefix(at + 1);
  if (!authority.empty() && authority.front() == '[') return std::string(authority.substr(1, authority.find(']') - 1));
  return std::string(authority.substr(0, authority.find(':')));
}

inline bool is_loopback_host(std::string_view host) {
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

/// A base URL as a config or the environment gives it: http(s), a host, no query string and no fragment (an
/// endpoint path appended to `...?tok=x` would end up inside the query). Trailing slashes are dropped.
inline result<std::string> check_base_url(std::string_view url) {
  while (!url.empty() && (url.back() == ' ' || url.back() == '/')) url.remove_suffix(1);
  while (!url.empty() && url.front() == ' ') url.remove_prefix(1);
  const std::string shown = redact_url(url);
  if (url.rfind("http://", 0) != 0 && url.rfind("https://", 0) != 0)
    return fail(errc::invalid_input, fmt::format("\"{}\" is not an http:// or https:// base URL", shown));
  if (url.find('?') != std::string_view::npos || url.find('#') != std::string_view::npos)
    return fail(errc::invalid_input,
                fmt::format("the base URL \"{}\" has a query string or a fragment; the endpoint path would be "
                            "appended inside it (put tokens in a key file or variable instead)",
                            shown));
  if (url_host(url).empty()) return fail(errc::invalid_input, fmt::format("the base URL \"{}\" has no host", shown));
  return std::string(url);
}

/// A warning when an API key would travel unencrypted to a host that is not this machine; nullopt otherwise.
inline std::optional<std::string> plain_http_key_warning(std::string_view url, bool has_key) {
  if (!has_key || url.rfind("http://", 0) != 0 || is_loopback_host(url_host(url))) return std::nullopt;
  return fmt::format("warning: the API key goes over plain http to {} (use https, or a server on this machine)",
                     redact_url(url));
}

}  // namespace spotter::transport
