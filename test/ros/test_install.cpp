// What a ROS user does with the package: in the README's workspace, `roslaunch rcvc_depth
// <file>` and `rosrun rcvc_depth <tool>` resolve by package name, once each (when the
// workspace's src/rcvc_depth was a link back to the repository, the package contained
// itself and roslaunch found every launch file through 40 paths and refused), catkin_lint
// is clean and the everyday tools' Python modules are there. Beyond its own workspace:
//  - builds a package of their own against it (test/downstream: find_package(catkin
//    COMPONENTS rcvc_depth), LibTorch model + PCL ground fit), from the devel space and
//    from the install space (catkin_make install, run by scripts/run_tests.sh first);
//  - runs it from the install space by package name: `roslaunch rcvc_depth play_bag.launch`
//    on a synthetic bag, metric model by default, and gets metric depth (abs_rel against
//    the rendered ground truth).
// The install-space commands run in a clean environment (env -i) that sources only
// install/setup.bash, so nothing of the devel space or the source tree can stand in.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "support/test_support.h"

namespace fs = std::filesystem;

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

// `cmd` in a shell that has sourced only `setup` (and /usr/bin first on PATH).
std::string clean_env(const std::string& setup, const std::string& cmd) {
  const std::string script = "source '" + setup + "' && " + cmd;
  std::string quoted;
  for (char c : script) quoted += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return "env -i HOME=\"$HOME\" PATH=/usr/bin:/bin OMP_WAIT_POLICY=PASSIVE bash -c '" + quoted +
         "'";
}

int free_port() {
  const int s = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  bind(s, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  getsockname(s, reinterpret_cast<sockaddr*>(&a), &len);
  const int port = ntohs(a.sin_port);
  close(s);
  return port;
}

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> v;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);)
    if (!l.empty()) v.push_back(l);
  return v;
}

class Install : public ::testing::Test {
 protected:
  void SetUp() override {
    tmp_ = fs::temp_directory_path() / ("rcvc_install_" + std::to_string(getpid()));
    fs::create_directories(tmp_);
    ASSERT_TRUE(fs::exists(std::string(RCVC_INSTALL_DIR) + "/setup.bash"))
        << "no install space at " << RCVC_INSTALL_DIR
        << " (scripts/run_tests.sh runs catkin_make install)";
  }
  void TearDown() override { fs::remove_all(tmp_); }

  // Configures, builds and runs test/downstream against the space of `setup`.
  void downstream(const std::string& setup, const std::string& space) {
    const std::string build = (tmp_ / ("downstream_" + space)).string();
    const Result b = run(clean_env(setup, "cmake -S '" + std::string(RCVC_SOURCE_DIR) +
                                              "/test/downstream' -B '" + build +
                                              "' -DCMAKE_BUILD_TYPE=Release > /dev/null && "
                                              "make -C '" +
                                              build + "' 2>&1 | tail -20"));
    ASSERT_EQ(b.rc, 0) << b.out;
    // The build used the space it was given, not the other one.
    const std::string cache = rcvc_test::read_bytes(build + "/CMakeCache.txt");
    const std::string other = space == "install" ? RCVC_DEVEL_DIR : RCVC_INSTALL_DIR;
    EXPECT_EQ(cache.find(other + "/"), std::string::npos)
        << "the " << space << " build saw " << other;
    const Result r =
        run(clean_env(setup, "'" + build + "/downstream' '" + std::string(RCVC_SOURCE_DIR) +
                                 "/models/default_metric.rcvc'"));
    ASSERT_EQ(r.rc, 0) << r.out;
    EXPECT_NE(r.out.find("downstream: model 320x96 metric, depth 96 x 320, ground fit valid "
                         "height 1.5000"),
              std::string::npos)
        << r.out;
  }

  fs::path tmp_;
};

}  // namespace

TEST_F(Install, DownstreamPackageBuildsAgainstTheDevelSpace) {
  downstream(std::string(RCVC_DEVEL_DIR) + "/setup.bash", "devel");
}

TEST_F(Install, DownstreamPackageBuildsAgainstTheInstallSpace) {
  downstream(std::string(RCVC_INSTALL_DIR) + "/setup.bash", "install");
}

TEST_F(Install, InstallSpaceLaunchesByPackageNameAndPublishesMetricDepth) {
  const std::string setup = std::string(RCVC_INSTALL_DIR) + "/setup.bash";
  const std::string data = (tmp_ / "synth").string(), out = (tmp_ / "out").string();
  const Result s =
      run(clean_env(setup, "rosrun rcvc_depth rcvc_synth --out '" + data +
                               "' --drives 1 --test-drives 1 --frames 12 --seed 5 --bag"));
  ASSERT_EQ(s.rc, 0) << s.out;
  const std::string drive = "2026_01_01_drive_0001_sync";
  const std::string bag = data + "/bags/" + drive + ".bag";
  ASSERT_TRUE(fs::exists(bag)) << s.out;
  const int port = free_port();
  // The launch file's default model (models/default_metric.rcvc in the install space),
  // scale_mode none; the launch ends once depth_recorder has written its summary. Played at
  // a quarter of its 10 Hz: a frame every 400 ms, so that a slow machine's first frames
  // (whose convolutions choose and pack their kernels: about six forwards) are not
  // dropped; at rate 1 a CI run whose inference averaged 204 ms dropped 4 of 12.
  const Result l = run(clean_env(setup, "timeout 240 roslaunch -p " + std::to_string(port) +
                                            " rcvc_depth play_bag.launch bag:='" + bag +
                                            "' rate:=0.25 delay:=4 "
                                            "standalone:=true num_threads:=2 record_dir:='" +
                                            out + "' groundtruth_dir:='" + data + "/2026_01_01/" +
                                            drive + "/proj_depth/groundtruth/image_02' > '" + out +
                                            ".log' 2>&1; echo launch exit $?"));
  const std::string summary = rcvc_test::read_bytes(out + "/summary.txt");
  ASSERT_FALSE(summary.empty()) << l.out << rcvc_test::read_bytes(out + ".log");
  std::printf("%s", summary.c_str());
  const std::string log = rcvc_test::read_bytes(out + ".log");
  EXPECT_NE(log.find("model '" + std::string(RCVC_INSTALL_DIR) +
                     "/share/rcvc_depth/models/default_metric.rcvc': ResNet-18 320x96, metric"),
            std::string::npos)
      << log;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(summary, m, std::regex(R"(frames out \(depth images\):\s+(\d+))")))
      << summary;
  EXPECT_GE(std::stoi(m[1]), 10) << summary;  // of 12 played
  ASSERT_TRUE(std::regex_search(
      summary, m,
      std::regex(R"(depth vs ground truth \(\d+ frames, \d+ pixels\): abs_rel ([0-9.]+))")))
      << summary;
  // Metres without any scaling: the metric model's abs_rel on an unseen town is ~0.13.
  EXPECT_LT(std::stod(m[1]), 0.25) << summary;
}

TEST(Workspace, RoslaunchFindsEachLaunchFileOnceByPackageName) {
  for (const std::string file :
       {"depth.launch", "adaptation.launch", "play_bag.launch bag:=x", "map.launch"}) {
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
  const Result r =
      run("/usr/bin/python3 -c 'import std_srvs.srv, diagnostic_msgs.msg, rosservice, "
          "dynamic_reconfigure.client; print(\"modules ok\")'");
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("modules ok"), std::string::npos) << r.out;
}
