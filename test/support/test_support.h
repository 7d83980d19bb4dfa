// What the tests share: temporary folders, reading and writing files, running a command.
// Standard library only.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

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

}  // namespace rcvc_test
