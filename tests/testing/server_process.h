// `voxcast-server serve` as a child process for the integration tests: on 127.0.0.1:0, over
// a store in a fresh directory (or the one `extra` names with --store), its port read from
// the line it prints when it listens. The kernel kills it if the test process dies.
#ifndef VOXCAST_TESTS_TESTING_SERVER_PROCESS_H_
#define VOXCAST_TESTS_TESTING_SERVER_PROCESS_H_

#include <sys/types.h>

#include <string>
#include <vector>

namespace voxcast::testing {

class ServerProcess {
 public:
  explicit ServerProcess(const std::vector<std::string>& extra = {});
  ~ServerProcess();
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  int port() const { return port_; }  // 0 when it did not start
  int metrics_port() const { return metrics_port_; }  // 0 without --metrics-listen
  pid_t pid() const { return pid_; }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }
  const std::string& dir() const { return dir_; }  // its directory: the store unless --store said otherwise
  // Gone at once, as a crashed replica (no shutdown).
  void Kill();
  // Waits for it to end by itself (killed from outside); true when it did within `seconds`.
  bool WaitForExit(double seconds);
  // SIGTERM, then the exit status (or -1 if it did not exit within 5 s).
  int Stop();

 private:
  std::string dir_;
  pid_t pid_ = -1;
  int port_ = 0, metrics_port_ = 0;
  bool stopped_ = false;
};

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_SERVER_PROCESS_H_
