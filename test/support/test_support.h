// What the tests share: temporary folders, reading and writing files, running a command,
// free ports, test data that must be there in CI. Standard library and POSIX only (the
// RCVC_REQUIRE_DATA macro expands to gtest's macros where it is used).
#pragma once

#include <fcntl.h>
#include <netinet/in.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace rcvc_test {

namespace fs = std::filesystem;

// <tmp>/rcvc_<name>_<pid>: unique per test process (not created).
inline fs::path temp_path(const std::string& name) {
  return fs::temp_directory_path() / ("rcvc_" + name + "_" + std::to_string(::getpid()));
}

// The same, created empty (anything left there by an earlier run is removed).
inline fs::path fresh_dir(const std::string& name) {
  const fs::path dir = temp_path(name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

inline std::string read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

// The numbers of the first line of a KITTI calibration file that starts with `key`
// (e.g. "P_rect_02:"), read here without the package's reader; empty when there is none.
inline std::vector<double> calib_row(const fs::path& file, const std::string& key) {
  std::istringstream in(read_bytes(file));
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) != 0) continue;
    std::istringstream is(line.substr(key.size()));
    std::vector<double> row;
    for (double x; is >> x;) row.push_back(x);
    return row;
  }
  return {};
}

inline void write_bytes(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary);
  out << bytes;
}

inline int exit_status(int rc) { return rc != -1 && WIFEXITED(rc) ? WEXITSTATUS(rc) : -1; }

// Runs `cmd` in the shell with stdout and stderr into the file `log`; its exit status
// (-1 when it did not exit normally).
inline int run(const std::string& cmd, const fs::path& log) {
  return exit_status(std::system((cmd + " > '" + log.string() + "' 2>&1").c_str()));
}

// The same with stdout and stderr into *out.
inline int run(const std::string& cmd, std::string* out) {
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  std::array<char, 4096> buf;
  out->clear();
  while (p && std::fgets(buf.data(), buf.size(), p)) *out += buf.data();
  return p ? exit_status(pclose(p)) : -1;
}

// Starts args[0] with args (no shell), stdout and stderr into the file `log`,
// OMP_WAIT_POLICY=PASSIVE; returns its pid.
inline pid_t spawn(const std::vector<std::string>& args, const std::string& log) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fd, 1);
    ::dup2(fd, 2);
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  return pid;
}

// Waits up to `seconds` for a spawned process; its exit status, 128 + the signal that
// ended it, or -1 on timeout (it is killed then).
inline int wait_for(pid_t pid, double seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < end) {
    int status = 0;
    if (::waitpid(pid, &status, WNOHANG) == pid) {
      return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, nullptr, 0);
  return -1;
}

// While it lives, no file this process writes can grow past `bytes` (RLIMIT_FSIZE, SIGXFSZ
// ignored): a write beyond fails with EFBIG, as on a full disk, for root too. Print
// nothing to a file meanwhile.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) {
    ::getrlimit(RLIMIT_FSIZE, &old_);
    old_handler_ = std::signal(SIGXFSZ, SIG_IGN);
    rlimit r = old_;
    r.rlim_cur = bytes;
    ok_ = ::setrlimit(RLIMIT_FSIZE, &r) == 0;
  }
  ~FileSizeLimit() {
    ::setrlimit(RLIMIT_FSIZE, &old_);
    std::signal(SIGXFSZ, old_handler_);
  }
  bool ok() const { return ok_; }
  FileSizeLimit(const FileSizeLimit&) = delete;
  FileSizeLimit& operator=(const FileSizeLimit&) = delete;

 private:
  rlimit old_{};
  void (*old_handler_)(int) = nullptr;
  bool ok_ = false;
};

// The abs_rel of subset "all" in an rcvc_eval --json file's text (its first "abs_rel" after
// "all"); NaN when the text has none.
inline double json_all_abs_rel(const std::string& json) {
  const size_t all = json.find("\"all\"");
  const size_t at = all == std::string::npos ? all : json.find("\"abs_rel\": ", all);
  return at == std::string::npos ? std::nan("") : std::stod(json.substr(at + 11));
}

// True in CI: the environment variable CI is set to anything but "", "0" or "false"
// (.ci/run runs `CI=true make test`).
inline bool in_ci() {
  const char* v = std::getenv("CI");
  if (!v) return false;
  const std::string s(v);
  return !(s.empty() || s == "0" || s == "false" || s == "False" || s == "FALSE");
}

// The first `n` frames of a KITTI odometry sequence (image_0/%06d.png, calib.txt, the first
// n lines of poses.txt) copied into `dst`: a short real drive for a test.
inline void copy_odometry_frames(const fs::path& src, const fs::path& dst, int n) {
  fs::create_directories(dst / "image_0");
  fs::copy_file(src / "calib.txt", dst / "calib.txt");
  std::ifstream in((src / "poses.txt").string());
  std::ofstream poses((dst / "poses.txt").string());
  std::string line;
  for (int i = 0; i < n && std::getline(in, line); ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "%06d.png", i);
    fs::copy_file(src / "image_0" / name, dst / "image_0" / name);
    poses << line << "\n";
  }
  if (!poses) throw std::runtime_error("copy_odometry_frames: cannot write " + dst.string());
}

// A TCP port on 127.0.0.1 that was free just now: the kernel picks it (bind to port 0),
// so tests in parallel do not collide on fixed numbers. (Another process may take it
// before the caller binds it; the kernel hands out ports in turn, so that is rare.)
inline int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("free_port: no socket");
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
                  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0;
  ::close(fd);
  if (!ok) throw std::runtime_error("free_port: bind/getsockname failed");
  return ntohs(a.sin_port);
}

}  // namespace rcvc_test

// In a test body: when the data file or folder `path` (outside this repository, e.g.
// ../shared/data) is missing, the test is skipped, and in CI (rcvc_test::in_ci()) it
// fails instead, so a CI run never goes green without the data its tests need.
#define RCVC_REQUIRE_DATA(path)                                                             \
  do {                                                                                      \
    const std::string rcvc_required_path_ = (path);                                         \
    if (!std::filesystem::exists(rcvc_required_path_)) {                                    \
      if (::rcvc_test::in_ci()) {                                                           \
        FAIL() << "test data missing (CI is set, so this fails): " << rcvc_required_path_; \
      } else {                                                                              \
        GTEST_SKIP() << "test data missing: " << rcvc_required_path_                        \
                     << " (skipped; with CI set this fails)";                               \
      }                                                                                     \
    }                                                                                       \
  } while (0)
