// rostest: a synthetic bag played with `rosbag play` delivers every image,
// camera_info and tf message, with matching image / camera_info stamps.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>

#include <cstdlib>
#include <filesystem>

#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/ros/synth_bag_writer.h"

namespace synth = rcvc_depth::core::synth;
namespace fs = std::filesystem;

TEST(SynthBagPlay, RosbagPlayDeliversEveryMessage) {
  const std::string bag =
      (fs::temp_directory_path() / ("rcvc_play_" + std::to_string(::getpid()) + ".bag")).string();
  synth::SequenceConfig cfg;
  cfg.frames = 15;
  cfg.width = 320;
  cfg.height = 96;
  const synth::Sequence seq(cfg);
  {
    synth::Renderer r(seq.camera());
    synth::RenderedFrame f;
    rcvc_depth::ros_layer::SynthBagWriter w(bag, seq.camera(), seq.base_to_camera());
    for (int i = 0; i < seq.size(); ++i) {
      seq.render(i, &r, &f);
      w.add(seq.time(i), seq.base_pose(i), f);
    }
    w.close();
  }

  ros::NodeHandle nh;
  std::vector<ros::Time> images, infos;
  int tfs = 0;
  auto s1 = nh.subscribe<sensor_msgs::Image>(
      "/camera/image_raw", 100,
      [&](const sensor_msgs::ImageConstPtr& m) { images.push_back(m->header.stamp); });
  auto s2 = nh.subscribe<sensor_msgs::CameraInfo>(
      "/camera/camera_info", 100,
      [&](const sensor_msgs::CameraInfoConstPtr& m) { infos.push_back(m->header.stamp); });
  auto s3 = nh.subscribe<tf2_msgs::TFMessage>("/tf", 100,
                                              [&](const tf2_msgs::TFMessageConstPtr&) { ++tfs; });
  // -d: wait after advertising so our subscribers are connected before playback.
  const std::string cmd = "PATH=/usr/bin:$PATH rosbag play -q -d 2 '" + bag + "' &";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(30.0);
  while (ros::ok() && ros::WallTime::now() < deadline &&
         (images.size() < 15 || infos.size() < 15 || tfs < 15)) {
    ros::spinOnce();
    ros::WallDuration(0.01).sleep();
  }
  EXPECT_EQ(images.size(), 15u);
  EXPECT_EQ(infos.size(), 15u);
  EXPECT_EQ(tfs, 15);
  EXPECT_EQ(images, infos);
  fs::remove(bag);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_synth_bag_play");
  return RUN_ALL_TESTS();
}
