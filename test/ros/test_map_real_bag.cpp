// rostest (map_real_bag.test): the first 10 frames of the real KITTI drive kitti_odometry_clip1,
// written as a bag by rcvc_drive_bag and played (at 2 frames a second of wall time: no frame
// is dropped) through the depth node (launch/depth.launch, the shipped metric model) and
// map_node (launch/map.launch): the live map has the voxels rcvc_map builds offline from the
// same drive folder at the same settings (the node's defaults: decimation 1, max_depth 80,
// 0.2 m voxels, rays cut at 20 m), to 0.5 %.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <ros/ros.h>
#include <std_srvs/Trigger.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>

#include "support/test_support.h"

namespace fs = std::filesystem;

namespace {

struct Counts {
  size_t occupied = 0, free = 0;
};

Counts count(const std::string& bt) {
  octomap::OcTree t(0.1);
  EXPECT_TRUE(t.readBinary(bt)) << bt;
  Counts c;
  const double r = t.getResolution();
  for (auto it = t.begin_leafs(); it != t.end_leafs(); ++it) {
    const size_t n = size_t(std::lround(std::pow(it.getSize() / r, 3)));
    (t.isNodeOccupied(*it) ? c.occupied : c.free) += n;
  }
  return c;
}

}  // namespace

TEST(MapRealBag, TheLiveMapOfARealDriveIsTheOfflineOne) {
  const fs::path src = fs::path(RCVC_SOURCE_DIR) / "../shared/data/real/kitti_odometry_clip1";
  RCVC_REQUIRE_DATA((src / "poses.txt").string());
  const fs::path dir = rcvc_test::fresh_dir("rcvc_map_real_bag");
  const fs::path seq = dir / "clip";
  rcvc_test::copy_odometry_frames(src, seq, 10);
  const std::string bag = (dir / "clip.bag").string();
  ASSERT_EQ(rcvc_test::run(std::string(RCVC_DRIVE_BAG_BIN) + " --drive " + seq.string() +
                               " --out " + bag,
                           dir / "bag.log"),
            0);
  ASSERT_TRUE(ros::service::waitForService("/rcvc_map/save_map", ros::Duration(60)));
  ros::Duration(3.0).sleep();  // the depth node's model loaded and warm
  const pid_t play = rcvc_test::spawn({"/usr/bin/rosbag", "play", "-q", "-d", "2", "-r", "0.2", bag},
                                      (dir / "play.log").string());
  ASSERT_EQ(rcvc_test::wait_for(play, 120.0), 0);
  ros::Duration(3.0).sleep();  // the last cloud through the depth node and map_node
  std_srvs::Trigger srv;
  ASSERT_TRUE(ros::service::call("/rcvc_map/save_map", srv));
  ASSERT_TRUE(srv.response.success) << srv.response.message;
  const Counts live = count(srv.response.message);

  const std::string offline = (dir / "offline").string();
  ASSERT_EQ(rcvc_test::run(std::string(RCVC_MAP_BIN) + " --model " + RCVC_SOURCE_DIR +
                               "/models/default_metric.rcvc --decimation 1 --max-depth 80 "
                               "--threads 2 --out " + offline + " " + seq.string(),
                           dir / "map.log"),
            0);
  const Counts off = count(offline + ".bt");
  std::printf("occupied voxels: live %zu, offline %zu; free: live %zu, offline %zu\n",
              live.occupied, off.occupied, live.free, off.free);
  ASSERT_GT(off.occupied, 1000u);
  EXPECT_NEAR(double(live.occupied), double(off.occupied), 0.005 * double(off.occupied));
  EXPECT_NEAR(double(live.free), double(off.free), 0.005 * double(off.free));
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_map_real_bag");
  ros::NodeHandle nh;
  return RUN_ALL_TESTS();
}
