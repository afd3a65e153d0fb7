// A user of spotter::policy: an NPZ archive written and read back (libzip), a WebSocket URL parsed.
#include <spotter/backends/policy/openpi_policy.hpp>
#include <spotter/codec/npz.hpp>
#include <spotter/transport/websocket.hpp>

#include <cstdio>

int main() {
  using namespace spotter;
  auto archive = npz::write_npz({{"actions", npz::Array::from_doubles({0.5, -1.0, 2.0}, {3})}});
  if (!archive) return 1;
  auto arrays = npz::read_npz(*archive);
  auto url = transport::parse_ws_url("ws://127.0.0.1:8000");
  if (!arrays || arrays->size() != 1 || !url) return 1;
  std::printf("npz round trip: %lld values, last %.1f; openpi port %s\n",
              static_cast<long long>(arrays->front().array.elements()), arrays->front().array.number(2),
              url->port.c_str());
  return 0;
}
