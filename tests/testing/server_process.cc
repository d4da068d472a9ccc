#include "tests/testing/server_process.h"

#include <signal.h>
#include <sys/wait.h>

#include <chrono>
#include <thread>

#include <nlohmann/json.hpp>

#include "tests/testing/test_data.h"

namespace voxcast::testing {

ServerProcess::ServerProcess(const std::vector<std::string>& extra) {
  dir_ = MakeTempDir("server");
  const std::string out = dir_ + "/stdout";
  const std::string bin = BinaryPath("voxcast-server");
  std::vector<std::string> args = {bin, "serve", "--listen", "127.0.0.1:0", "--store", dir_};
  args.insert(args.end(), extra.begin(), extra.end());
  pid_ = SpawnProcess(args, out, dir_ + "/stderr");
  for (int i = 0; i < 400 && port_ == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(25));
    const std::string text = ReadBytes(out);
    if (text.find('\n') == std::string::npos) continue;
    const auto j = nlohmann::json::parse(text.substr(0, text.find('\n')), nullptr, false);
    if (!j.is_object() || !j.contains("port")) break;
    port_ = j["port"].get<int>();
    if (j.contains("metrics_port") && j["metrics_port"].is_number()) metrics_port_ = j["metrics_port"].get<int>();
  }
}

ServerProcess::~ServerProcess() { Kill(); }

void ServerProcess::Kill() {
  if (pid_ > 0 && !stopped_) {
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    stopped_ = true;
  }
}

bool ServerProcess::WaitForExit(double seconds) {
  if (pid_ <= 0 || stopped_) return true;
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < until) {
    if (waitpid(pid_, nullptr, WNOHANG) == pid_) {
      stopped_ = true;
      return true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

int ServerProcess::Stop() {
  kill(pid_, SIGTERM);
  for (int i = 0; i < 100; ++i) {
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      stopped_ = true;
      return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return -1;
}

}  // namespace voxcast::testing
