// The synthetic bag: three topics with the right types and counts, identical image /
// camera_info stamps, an optical frame id, the odom -> base_link -> camera TF chain,
// and `rosbag info` agreeing.
#include <gtest/gtest.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>

#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/ros/synth_bag_writer.h"
#include "support/test_support.h"

namespace synth = rcvc_depth::core::synth;
using rcvc_depth::ros_layer::SynthBagWriter;
namespace fs = std::filesystem;

namespace {

}  // namespace

class SynthBag : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    path_ =
        (fs::temp_directory_path() / ("rcvc_bag_" + std::to_string(::getpid()) + ".bag")).string();
    synth::SequenceConfig cfg;
    cfg.frames = 12;
    cfg.width = 320;
    cfg.height = 96;
    seq_ = new synth::Sequence(cfg);
    synth::Renderer r(seq_->camera());
    SynthBagWriter w(path_, seq_->camera(), seq_->base_to_camera());
    for (int i = 0; i < seq_->size(); ++i) {
      seq_->render(i, &r, &frame_);
      w.add(seq_->time(i), seq_->base_pose(i), frame_);
    }
    w.close();
  }
  static void TearDownTestSuite() {
    fs::remove(path_);
    delete seq_;
  }
  static std::string path_;
  static synth::Sequence* seq_;
  static synth::RenderedFrame frame_;  // the last frame written
};
std::string SynthBag::path_;
synth::Sequence* SynthBag::seq_ = nullptr;
synth::RenderedFrame SynthBag::frame_;

TEST_F(SynthBag, HasThreeTopicsWithTypesAndCounts) {
  ASSERT_TRUE(fs::exists(path_));
  EXPECT_FALSE(fs::exists(path_ + ".tmp"));
  rosbag::Bag bag(path_, rosbag::bagmode::Read);
  rosbag::View view(bag);
  std::map<std::string, std::pair<std::string, int>> topics;
  for (const rosbag::ConnectionInfo* c : view.getConnections())
    topics[c->topic].first = c->datatype;
  for (const rosbag::MessageInstance& m : view) topics[m.getTopic()].second++;
  ASSERT_EQ(topics.size(), 3u);
  EXPECT_EQ(topics["/camera/image_raw"], std::make_pair(std::string("sensor_msgs/Image"), 12));
  EXPECT_EQ(topics["/camera/camera_info"],
            std::make_pair(std::string("sensor_msgs/CameraInfo"), 12));
  EXPECT_EQ(topics["/tf"], std::make_pair(std::string("tf2_msgs/TFMessage"), 12));
}

TEST_F(SynthBag, ImagesAndCameraInfoShareStampsAndOpticalFrame) {
  rosbag::Bag bag(path_, rosbag::bagmode::Read);
  rosbag::View view(bag);
  std::vector<ros::Time> image_stamps, info_stamps;
  sensor_msgs::Image::ConstPtr last;
  for (const rosbag::MessageInstance& m : view) {
    if (auto img = m.instantiate<sensor_msgs::Image>()) {
      EXPECT_EQ(img->encoding, "rgb8");
      EXPECT_EQ(img->header.frame_id, "camera_optical_frame");
      EXPECT_EQ(img->width, 320u);
      EXPECT_EQ(img->step, 960u);
      image_stamps.push_back(img->header.stamp);
      last = img;
    } else if (auto info = m.instantiate<sensor_msgs::CameraInfo>()) {
      EXPECT_EQ(info->header.frame_id, "camera_optical_frame");
      EXPECT_NEAR(info->K[0], 0.58 * 320, 1e-9);
      EXPECT_NEAR(info->P[6], 0.5 * 96, 1e-9);
      info_stamps.push_back(info->header.stamp);
    }
  }
  ASSERT_EQ(image_stamps.size(), 12u);
  EXPECT_EQ(image_stamps, info_stamps);
  EXPECT_NEAR((image_stamps[1] - image_stamps[0]).toSec(), 0.1, 1e-6);  // 10 Hz
  ASSERT_TRUE(last);
  EXPECT_EQ(std::memcmp(last->data.data(), frame_.rgb.data, last->data.size()), 0);
}

TEST_F(SynthBag, TfChainsOdomBaseLinkAndCameraLikeACar) {
  rosbag::Bag bag(path_, rosbag::bagmode::Read);
  rosbag::View view(bag, rosbag::TopicQuery("/tf"));
  int n = 0;
  for (const rosbag::MessageInstance& m : view) {
    auto tf = m.instantiate<tf2_msgs::TFMessage>();
    ASSERT_TRUE(tf);
    ASSERT_EQ(tf->transforms.size(), 2u);
    EXPECT_EQ(tf->transforms[0].header.frame_id, "odom");
    EXPECT_EQ(tf->transforms[0].child_frame_id, "base_link");
    EXPECT_EQ(tf->transforms[1].header.frame_id, "base_link");
    EXPECT_EQ(tf->transforms[1].child_frame_id, "camera_optical_frame");
    EXPECT_NEAR(tf->transforms[1].transform.translation.z, 1.65, 1e-9);
    // REP 103: optical z (forward) is base x: q rotates (0,0,1) to (1,0,0).
    const auto& q = tf->transforms[1].transform.rotation;
    const Eigen::Quaterniond eq(q.w, q.x, q.y, q.z);
    EXPECT_NEAR((eq * Eigen::Vector3d::UnitZ() - Eigen::Vector3d::UnitX()).norm(), 0.0, 1e-9);
    const auto& t = tf->transforms[0].transform.translation;
    EXPECT_NEAR(t.x, seq_->base_pose(n).translation().x(), 1e-9);
    ++n;
  }
  EXPECT_EQ(n, 12);
}

TEST_F(SynthBag, RosbagInfoListsTheTopics) {
  std::string info;
  rcvc_test::run("PATH=/usr/bin:$PATH rosbag info --yaml '" + path_ + "'", &info);
  EXPECT_NE(info.find("messages: 36"), std::string::npos) << info;
  for (const char* t :
       {"topic: /camera/image_raw", "topic: /camera/camera_info", "topic: /tf",
        "type: sensor_msgs/Image", "type: sensor_msgs/CameraInfo", "type: tf2_msgs/TFMessage"}) {
    EXPECT_NE(info.find(t), std::string::npos) << t << "\n" << info;
  }
}
