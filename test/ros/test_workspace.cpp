// The workspace the README's commands build: `roslaunch rcvc_depth <file>` and
// `rosrun rcvc_depth <tool>` resolve by package name, once each. (When the workspace's
// src/rcvc_depth was a link back to the repository, the package contained itself and
// roslaunch found every launch file through 40 paths and refused.)
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <sstream>
#include <string>
#include <set>
#include <vector>

namespace {

struct Result {
  int rc = -1;
  std::string out;
};

Result run(const std::string& cmd) {
  Result r;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int status = pclose(p);
  r.rc = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> v;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);)
    if (!l.empty()) v.push_back(l);
  return v;
}

}  // namespace

TEST(Workspace, RoslaunchFindsEachLaunchFileOnceByPackageName) {
  for (const std::string file : {"depth.launch", "adaptation.launch", "play_bag.launch bag:=x"}) {
    const Result r = run("roslaunch --files rcvc_depth " + file);
    EXPECT_EQ(r.rc, 0) << file << ":\n" << r.out;
    const auto l = lines(r.out);  // the file and what it includes, each once
    const std::string name = file.substr(0, file.find(' '));
    const std::string path = std::string(RCVC_WS_PACKAGE) + "/launch/" + name;
    EXPECT_EQ(std::count(l.begin(), l.end(), path), 1) << r.out;
    EXPECT_EQ(std::set<std::string>(l.begin(), l.end()).size(), l.size()) << r.out;
    EXPECT_EQ(r.out.find("multiple files"), std::string::npos) << r.out;
  }
}

TEST(Workspace, RosrunFindsTheToolsByPackageName) {
  const Result r = run("rosrun rcvc_depth rcvc_info --help");
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(r.out.rfind("usage: rcvc_info", 0), 0u) << r.out;
  EXPECT_EQ(r.out.find("loop"), std::string::npos) << r.out;
}

// catkin_lint (warnings and errors): none left unless ignored in CMakeLists.txt with a
// pragma and the reason beside it.
TEST(Workspace, CatkinLintFindsNoProblems) {
  const Result r = run("catkin_lint -W1 " + std::string(RCVC_WS_PACKAGE));
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("checked 1 packages and found 0 problems"), std::string::npos) << r.out;
}

// The everyday tools on a machine set up by scripts/install_deps.sh: `rosservice call
// .../save_checkpoint` needs std_srvs' Python module, `rostopic echo /diagnostics`
// diagnostic_msgs', rosrun rosbash (above), dynparam the dynamic_reconfigure client.
TEST(Workspace, TheToolsPythonModulesAreInstalled) {
  const Result r = run(
      "/usr/bin/python3 -c 'import std_srvs.srv, diagnostic_msgs.msg, rosservice, "
      "dynamic_reconfigure.client; print(\"modules ok\")'");
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("modules ok"), std::string::npos) << r.out;
}
