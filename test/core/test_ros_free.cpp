// rcvc_depth_core must not include ROS: scan its headers and sources.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <regex>
#include <string>
#include <vector>

namespace fs = std::filesystem;

TEST(CoreLibrary, IncludesNoRosHeader) {
  const std::regex ros_include(
      R"(#\s*include\s*[<"](ros/|nodelet/|image_transport/|cv_bridge/|sensor_msgs/|std_msgs/|)"
      R"(geometry_msgs/|tf2|tf2_ros/|pcl_ros/|pcl_conversions/|pluginlib/|rosbag/|)"
      R"(diagnostic_updater/|dynamic_reconfigure/))");
  const fs::path root(RCVC_SOURCE_DIR);
  std::vector<std::string> offenders;
  int files = 0;
  for (const auto& dir : {root / "include/rcvc_depth/core", root / "src/core"}) {
    ASSERT_TRUE(fs::is_directory(dir)) << dir;
    for (const auto& entry : fs::recursive_directory_iterator(dir)) {
      if (!entry.is_regular_file()) continue;
      ++files;
      std::ifstream in(entry.path());
      std::string line;
      int n = 0;
      while (std::getline(in, line)) {
        ++n;
        if (std::regex_search(line, ros_include)) {
          offenders.push_back(entry.path().string() + ":" + std::to_string(n) + ": " + line);
        }
      }
    }
  }
  EXPECT_GE(files, 10);  // the scan really saw the core
  EXPECT_EQ(offenders.size(), 0u) << (offenders.empty() ? "" : offenders.front());
}
