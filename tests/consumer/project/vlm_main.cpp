// A user of spotter::vlm: one request over the HTTP client (to a closed port), a replica list.
#include <spotter/backends/vlm/chat.hpp>
#include <spotter/spotter.hpp>

#include <cstdio>

int main() {
  using namespace spotter;
  auto pool = vlm::ReplicaPool::parse("http://127.0.0.1:1,http://127.0.0.1:2");
  if (!pool) return 1;
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor());
  transport::RetryOptions once;
  once.max_retries = 0;
  vlm::ChatClient<RealClock> chat(http, clock,
                                  vlm::ChatEndpoint{"http://127.0.0.1:1", "m", "", vlm::ThinkingOff::not_sent}, once);
  auto reply = run_to_completion(clock, chat.complete(vlm::ChatRequest{}));
  if (!reply || *reply) return 1;
  std::printf("%zu replicas; refused: %s\n", pool->size(), std::string(to_string((*reply).error().code)).c_str());
  return 0;
}
