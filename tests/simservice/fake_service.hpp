#pragma once
// python/spotter_sim_server.py with its FakeEnv test double, started by a test on 127.0.0.1 (any free ports).
#include <regex>
#include <stdexcept>
#include <string>
#include <vector>

#include "policy/python_server.hpp"

#ifndef SPOTTER_SIM_SERVER
#error "SPOTTER_SIM_SERVER must name python/spotter_sim_server.py"
#endif

namespace spotter::test {

/// The Python server with FakeEnv (or `--env robosuite` over the robosuite test double of
/// tests/simservice/fake_robosuite); its first line names both ports.
struct FakeService {
  explicit FakeService(std::vector<std::string> extra = {}, const std::string& env = "fake")
      : process(SPOTTER_SIM_SERVER, args(std::move(extra), env)) {
    std::smatch m;
    const std::regex ports(R"(on (http://127\.0\.0\.1:\d+), oracle port (http://127\.0\.0\.1:\d+))");
    if (!std::regex_search(process.first_line(), m, ports))
      throw std::runtime_error("spotter_sim_server.py did not start: " + process.first_line());
    url = m[1];
    oracle_url = m[2];
  }
  static std::vector<std::string> args(std::vector<std::string> extra, const std::string& env) {
    std::vector<std::string> a{"--env", env, "--max-sessions", "2"};
    a.insert(a.end(), extra.begin(), extra.end());
    return a;
  }
  PythonProcess process;
  std::string url, oracle_url;
};

}  // namespace spotter::test
