// A user of spotter::simservice alone: a simulator behind the protocol, without MuJoCo or OSMesa. Reads a
// service's /v1/info body, then asks a closed port for it.
#include <spotter/backends/simservice/remote_env.hpp>
#include <spotter/spotter.hpp>

#include <chrono>
#include <cstdio>

int main() {
  using namespace spotter;
  auto info = simservice::parse_info(
      R"({"protocol":"spotter-sim","version":1,"simulator":"robosuite","arms":1,"action_dims":7,)"
      R"("control_rate_hz":20,"translation_scale_m":0.05,"rotation_scale_rad":0.5,"gripper_settle_steps":4,)"
      R"("max_sessions":1,"workspace":[[-0.5,-0.5,0.8],[0.5,0.5,1.3]],)"
      R"("cameras":[{"name":"agentview","width":128,"height":128}],)"
      R"("tasks":[{"id":"Lift","instruction":"lift the cube","official_steps":300}]})");
  if (!info) {
    std::printf("%s\n", info.error().describe().c_str());
    return 1;
  }
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor());
  auto absent =
      run_to_completion(clock, simservice::fetch_info(http, clock, "http://127.0.0.1:1", std::chrono::seconds(5)));
  if (!absent || *absent) return 1;
  std::printf("%s with %zu task; absent service: %s\n", info->simulator.c_str(), info->tasks.size(),
              std::string(to_string(absent->error().code)).c_str());
  return 0;
}
