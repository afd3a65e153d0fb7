#pragma once
// A fixture server written in Python (Debian's /usr/bin/python3 with numpy, msgpack, websockets), started by a
// test: the script prints "PORT <n>" on its first line; the server is killed (SIGKILL) and reaped when this goes.
// Also runs a Python tool to completion and returns what it printed.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#ifndef SPOTTER_POLICY_FIXTURES
#error "SPOTTER_POLICY_FIXTURES must name tests/policy/fixtures"
#endif

namespace spotter::test {

inline constexpr const char* python = "/usr/bin/python3";
inline std::string fixture(const std::string& name) { return std::string(SPOTTER_POLICY_FIXTURES) + "/" + name; }

/// A Python program started by a test: `/usr/bin/python3 -u PATH ARGS...`, its first line of output read; killed
/// (SIGKILL) and reaped when this goes.
class PythonProcess {
 public:
  PythonProcess(const std::string& path, const std::vector<std::string>& args) {
    int out[2];
    if (::pipe2(out, O_CLOEXEC) != 0) throw std::runtime_error("pipe");
    std::vector<std::string> argv_strings{python, "-u", path};
    argv_strings.insert(argv_strings.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& a : argv_strings) argv.push_back(a.data());
    argv.push_back(nullptr);
    pid_ = ::fork();
    if (pid_ < 0) throw std::runtime_error("fork");
    if (pid_ == 0) {
      ::dup2(out[1], STDOUT_FILENO);
      ::execv(python, argv.data());
      ::_exit(127);
    }
    ::close(out[1]);
    char c = 0;
    while (::read(out[0], &c, 1) == 1 && c != '\n') first_line_ += c;
    ::close(out[0]);
  }
  ~PythonProcess() { stop(); }
  PythonProcess(const PythonProcess&) = delete;
  PythonProcess& operator=(const PythonProcess&) = delete;

  const std::string& first_line() const noexcept { return first_line_; }
  /// Waits until the process has exited (a test that made it exit) and returns its wait status.
  int wait() {
    int status = 0;
    if (pid_ > 0 && ::waitpid(pid_, &status, 0) == pid_) pid_ = -1;
    return status;
  }
  void stop() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
      pid_ = -1;
    }
  }

 private:
  pid_t pid_ = -1;
  std::string first_line_;
};

/// A fixture server of tests/policy/fixtures: its first line is "PORT <n>".
class PythonServer {
 public:
  explicit PythonServer(const std::string& script) : process_(fixture(script), {}) {
    const std::string& line = process_.first_line();
    if (line.rfind("PORT ", 0) != 0) {
      process_.stop();
      throw std::runtime_error(script + " did not start (printed \"" + line + "\")");
    }
    port_ = std::stoi(line.substr(5));
  }

  int port() const noexcept { return port_; }
  std::string http(const std::string& path = "") const { return "http://127.0.0.1:" + std::to_string(port_) + path; }
  std::string ws(const std::string& path = "") const { return "ws://127.0.0.1:" + std::to_string(port_) + path; }

 private:
  PythonProcess process_;
  int port_ = 0;
};

/// Runs `/usr/bin/python3 fixtures/SCRIPT ARGS...` and returns its standard output; throws if it fails.
inline std::string run_python(const std::string& script, const std::vector<std::string>& args) {
  std::string command = std::string(python) + " " + fixture(script);
  for (const auto& a : args) command += " '" + a + "'";
  FILE* pipe = ::popen(command.c_str(), "r");
  if (pipe == nullptr) throw std::runtime_error("popen " + command);
  std::string out;
  std::array<char, 4096> buffer{};
  std::size_t n = 0;
  while ((n = std::fread(buffer.data(), 1, buffer.size(), pipe)) > 0) out.append(buffer.data(), n);
  if (::pclose(pipe) != 0) throw std::runtime_error(command + " failed");
  return out;
}

}  // namespace spotter::test
