// rostest: depth_node processes (rcvc_depth/DepthNodelet through nodelet::Loader) fed
// with images + camera_info through a real roscore. Checks headers, camera_info
// scaling, the organized cloud and its re-projection, decimation and max_depth, lazy
// subscription, bad inputs (named error, next good frame still served), frame dropping,
// diagnostics and the fatal error for a missing model.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <dynamic_reconfigure/Reconfigure.h>
#include <geometry_msgs/TransformStamped.h>
#include <gtest/gtest.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Log.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>
#include <sensor_msgs/image_encodings.h>
#include <signal.h>
#include <sys/wait.h>
#include <tf2_ros/static_transform_broadcaster.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <sstream>
#include <vector>

#include "rcvc_depth/core/infer/depth_model.h"
#include "support/node_test_support.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
namespace enc = sensor_msgs::image_encodings;

namespace {

constexpr uint32_t kW = 640, kH = 192;  // camera; the model is 320 x 96
const std::string kFrame = "cam_optical";

using rcvc_test::Latest;
using rcvc_test::spin_until;
using rcvc_test::wait_exit;

pid_t spawn(const std::vector<std::string>& args, const std::string& log) {
  return rcvc_test::spawn_node(RCVC_DEPTH_NODE, args, log);
}

void stop(pid_t pid) { rcvc_test::stop_node(pid); }

sensor_msgs::ImagePtr make_image(const ros::Time& stamp, const std::string& encoding = enc::RGB8,
                                 uint32_t w = kW, uint32_t h = kH) {
  auto m = boost::make_shared<sensor_msgs::Image>();
  m->header.stamp = stamp;
  m->header.frame_id = kFrame;
  m->encoding = encoding;
  m->width = w;
  m->height = h;
  const int bpp = enc::isColor(encoding) || enc::isMono(encoding)
                      ? enc::numChannels(encoding) * enc::bitDepth(encoding) / 8
                      : 1;
  m->step = w * bpp;
  m->data.resize(static_cast<size_t>(m->step) * h);
  cv::Mat noise(1, static_cast<int>(m->data.size()), CV_8UC1, m->data.data());
  cv::RNG rng(7);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 256);  // texture, so depth varies over the image
  return m;
}

sensor_msgs::CameraInfoPtr make_info(const ros::Time& stamp, uint32_t w = kW, uint32_t h = kH) {
  auto c = boost::make_shared<sensor_msgs::CameraInfo>();
  c->header.stamp = stamp;
  c->header.frame_id = kFrame;
  c->width = w;
  c->height = h;
  c->distortion_model = "plumb_bob";
  c->D.assign(5, 0.0);
  c->K = {0.58 * w, 0, 0.5 * w - 0.5, 0, 1.92 * h, 0.5 * h - 0.5, 0, 0, 1};
  c->R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  c->P = {0.58 * w, 0, 0.5 * w - 0.5, 0, 0, 1.92 * h, 0.5 * h - 0.5, 0, 0, 0, 1, 0};
  return c;
}

ros::Time next_stamp() {
  static int n = 0;
  return ros::Time(1700000000 + (++n), 250000000);
}

}  // namespace

class DepthNodeletTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    tmp_ = (fs::temp_directory_path() / ("rcvc_nodelet_" + std::to_string(getpid()))).string();
    fs::create_directories(tmp_);
    model_ = tmp_ + "/random_320x96.rcvc";
    relative_model_ = tmp_ + "/random_relative_320x96.rcvc";
    rcvc_depth::core::ModelCard card;
    card.width = 320;
    card.height = 96;
    card.metric = true;  // the plumbing tests read depth/image and depth/points
    torch::manual_seed(1);
    rcvc_depth::core::DepthModel(card).save(model_);
    card.metric = false;  // a mono-trained model's card: relative units
    torch::manual_seed(1);
    rcvc_depth::core::DepthModel(card).save(relative_model_);
    nh_ = new ros::NodeHandle;
    // Node a: model-size output. Node b: crop (a hood), input-size output, fixed scale 2,
    // cloud in a tf target frame.
    pid_a_ = spawn({"__name:=rcvc_depth", "__ns:=/a", "image:=cam/image_raw", "_model:=" + model_,
                    "_num_threads:=1", "_output_size:=model"},
                   tmp_ + "/a.log");
    pid_b_ =
        spawn({"__name:=rcvc_depth", "__ns:=/b", "image:=cam/image_raw", "_model:=" + model_,
               "_num_threads:=1", "_output_size:=input", "_crop_width:=640", "_crop_height:=160",
               "_scale_mode:=fixed", "_scale_factor:=2.0", "_target_frame:=b_base"},
              tmp_ + "/b.log");
    for (const char* ns : {"a", "b"}) {
      pub_image_[ns] =
          nh_->advertise<sensor_msgs::Image>(std::string("/") + ns + "/cam/image_raw", 20);
      pub_info_[ns] =
          nh_->advertise<sensor_msgs::CameraInfo>(std::string("/") + ns + "/cam/camera_info", 20);
    }
    up_ = spin_until(
        [] {
          ros::master::V_TopicInfo topics;
          ros::master::getTopics(topics);
          int n = 0;
          for (const auto& t : topics)
            n += t.name == "/a/depth/points" || t.name == "/b/depth/points";
          return n == 2;
        },
        90.0);
  }

  static void TearDownTestSuite() {
    stop(pid_a_);
    stop(pid_b_);
    delete nh_;
    fs::remove_all(tmp_);
  }

  void SetUp() override {
    ASSERT_TRUE(up_) << "depth_node did not come up:\n"
                     << rcvc_test::read_bytes(tmp_ + "/a.log") << rcvc_test::read_bytes(tmp_ + "/b.log");
  }

  // Waits until node `ns` subscribes to the camera, then publishes info + image.
  static void publish(const std::string& ns, const sensor_msgs::ImagePtr& image,
                      const sensor_msgs::CameraInfoPtr& info) {
    ASSERT_TRUE(spin_until(
        [&] {
          return pub_image_[ns].getNumSubscribers() > 0 && pub_info_[ns].getNumSubscribers() > 0;
        },
        20.0))
        << "node " << ns << " never subscribed to the camera";
    pub_info_[ns].publish(info);
    pub_image_[ns].publish(image);
  }

  // Node b publishes its cloud in b_base: the camera 1.5 m above it, not rotated.
  static void broadcast_b_base(tf2_ros::StaticTransformBroadcaster& broadcaster) {
    geometry_msgs::TransformStamped tf;
    tf.header.frame_id = "b_base";
    tf.child_frame_id = kFrame;
    tf.transform.translation.z = 1.5;
    tf.transform.rotation.w = 1.0;
    broadcaster.sendTransform(tf);
  }

  // Sends a new frame to node b until `arrived(stamp)` (the first may beat the tf); the
  // stamp that arrived in *t.
  static bool frame_to_b(ros::Time* t, const std::function<bool(const ros::Time&)>& arrived) {
    for (int attempt = 0; attempt < 5; ++attempt) {
      *t = next_stamp();
      publish("b", make_image(*t), make_info(*t));
      if (spin_until([&] { return arrived(*t); }, 20.0)) return true;
    }
    return false;
  }

  static bool reconfigure(const std::string& ns, const std::map<std::string, double>& doubles,
                          const std::map<std::string, int>& ints,
                          const std::map<std::string, bool>& bools = {}) {
    dynamic_reconfigure::Reconfigure srv;
    for (const auto& [k, v] : bools) {
      dynamic_reconfigure::BoolParameter p;
      p.name = k;
      p.value = v;
      srv.request.config.bools.push_back(p);
    }
    for (const auto& [k, v] : doubles) {
      dynamic_reconfigure::DoubleParameter p;
      p.name = k;
      p.value = v;
      srv.request.config.doubles.push_back(p);
    }
    for (const auto& [k, v] : ints) {
      dynamic_reconfigure::IntParameter p;
      p.name = k;
      p.value = v;
      srv.request.config.ints.push_back(p);
    }
    return ros::service::call("/" + ns + "/rcvc_depth/set_parameters", srv);
  }

  static std::string tmp_, model_, relative_model_;
  static pid_t pid_a_, pid_b_;
  static bool up_;
  static ros::NodeHandle* nh_;
  static std::map<std::string, ros::Publisher> pub_image_, pub_info_;
};

std::string DepthNodeletTest::tmp_, DepthNodeletTest::model_, DepthNodeletTest::relative_model_;
pid_t DepthNodeletTest::pid_a_ = -1, DepthNodeletTest::pid_b_ = -1;
bool DepthNodeletTest::up_ = false;
ros::NodeHandle* DepthNodeletTest::nh_ = nullptr;
std::map<std::string, ros::Publisher> DepthNodeletTest::pub_image_, DepthNodeletTest::pub_info_;

TEST_F(DepthNodeletTest, SubscribesToTheCameraOnlyWhileAnOutputHasSubscribers) {
  auto& image = pub_image_["a"];
  auto& info = pub_info_["a"];
  EXPECT_TRUE(spin_until([&] { return image.getNumSubscribers() == 0; }, 5.0));
  for (const std::string topic : {"/a/depth/image", "/a/depth/points", "/a/depth/image_color"}) {
    ros::Subscriber s =
        topic == "/a/depth/points"
            ? nh_->subscribe<sensor_msgs::PointCloud2>(
                  topic, 1,
                  boost::function<void(const sensor_msgs::PointCloud2ConstPtr&)>(
                      [](const auto&) {}))
            : nh_->subscribe<sensor_msgs::Image>(
                  topic, 1,
                  boost::function<void(const sensor_msgs::ImageConstPtr&)>([](const auto&) {}));
    EXPECT_TRUE(spin_until(
        [&] { return image.getNumSubscribers() == 1 && info.getNumSubscribers() == 1; }, 10.0))
        << topic;
    s.shutdown();
    EXPECT_TRUE(spin_until(
        [&] { return image.getNumSubscribers() == 0 && info.getNumSubscribers() == 0; }, 10.0))
        << "still subscribed to the camera after the last " << topic << " subscriber left";
  }
}

// depth/camera_info alone is an output too (a consumer that reads only the intrinsics, or
// subscribes to it first): the camera is subscribed and the info arrives for each frame.
// With two subscribers on one output, the first leaving keeps the camera subscribed.
TEST_F(DepthNodeletTest, CameraInfoAloneAndTwoSubscribersKeepTheCameraSubscribed) {
  auto& image = pub_image_["a"];
  auto& info = pub_info_["a"];
  ASSERT_TRUE(spin_until([&] { return image.getNumSubscribers() == 0; }, 5.0));
  {
    Latest<sensor_msgs::CameraInfo> depth_info;
    depth_info.listen(*nh_, "/a/depth/camera_info");
    ASSERT_TRUE(spin_until(
        [&] { return image.getNumSubscribers() == 1 && info.getNumSubscribers() == 1; }, 10.0))
        << "depth/camera_info alone does not subscribe to the camera";
    const ros::Time t = next_stamp();
    publish("a", make_image(t), make_info(t));
    ASSERT_TRUE(spin_until([&] { return depth_info.at(t) != nullptr; }, 60.0))
        << "no depth/camera_info for a frame while it is the only output subscribed";
    EXPECT_EQ(depth_info.at(t)->width, 320u);
  }
  ASSERT_TRUE(spin_until([&] { return image.getNumSubscribers() == 0; }, 10.0));
  auto nothing = boost::function<void(const sensor_msgs::ImageConstPtr&)>([](const auto&) {});
  ros::Subscriber first = nh_->subscribe<sensor_msgs::Image>("/a/depth/image", 1, nothing);
  ros::Subscriber second = nh_->subscribe<sensor_msgs::Image>("/a/depth/image", 1, nothing);
  ASSERT_TRUE(spin_until([&] { return image.getNumSubscribers() == 1; }, 10.0));
  first.shutdown();
  // The disconnect of the first reaches the node; the camera stays subscribed.
  ros::WallDuration(1.0).sleep();
  EXPECT_FALSE(spin_until([&] { return image.getNumSubscribers() == 0; }, 2.0))
      << "unsubscribed from the camera while depth/image still has a subscriber";
  second.shutdown();
  EXPECT_TRUE(spin_until([&] { return image.getNumSubscribers() == 0; }, 10.0));
}

TEST_F(DepthNodeletTest, OutputsCarryTheInputHeaderAndCameraInfoMatchesTheirSize) {
  Latest<sensor_msgs::Image> depth, color;
  Latest<sensor_msgs::CameraInfo> info;
  Latest<sensor_msgs::PointCloud2> points;
  depth.listen(*nh_, "/a/depth/image");
  color.listen(*nh_, "/a/depth/image_color");
  info.listen(*nh_, "/a/depth/camera_info");
  points.listen(*nh_, "/a/depth/points");
  ASSERT_TRUE(reconfigure("a", {{"min_depth", 0.0}, {"max_depth", 0.0}}, {{"decimation", 1}}));
  const ros::Time t = next_stamp();
  const auto in_info = make_info(t);
  publish("a", make_image(t), in_info);
  ASSERT_TRUE(
      spin_until([&] { return depth.at(t) && color.at(t) && info.at(t) && points.at(t); }, 60.0));
  const auto d = depth.at(t);
  EXPECT_EQ(d->header.frame_id, kFrame);
  EXPECT_EQ(d->encoding, enc::TYPE_32FC1);
  EXPECT_EQ(d->width, 320u);
  EXPECT_EQ(d->height, 96u);
  EXPECT_EQ(color.at(t)->header.frame_id, kFrame);
  EXPECT_EQ(color.at(t)->encoding, enc::BGR8);
  const auto ci = info.at(t);
  EXPECT_EQ(ci->header.frame_id, kFrame);
  EXPECT_EQ(ci->width, 320u);
  EXPECT_EQ(ci->height, 96u);
  // Half size: f halves; pixel centres map as (c + 0.5) / 2 - 0.5 (cv::resize).
  EXPECT_DOUBLE_EQ(ci->K[0], in_info->K[0] / 2);
  EXPECT_DOUBLE_EQ(ci->K[4], in_info->K[4] / 2);
  EXPECT_DOUBLE_EQ(ci->K[2], (in_info->K[2] + 0.5) / 2 - 0.5);
  EXPECT_DOUBLE_EQ(ci->K[5], (in_info->K[5] + 0.5) / 2 - 0.5);
  EXPECT_DOUBLE_EQ(ci->P[0], ci->K[0]);
  EXPECT_DOUBLE_EQ(ci->P[6], ci->K[5]);
  const auto pc = points.at(t);
  EXPECT_EQ(pc->header.frame_id, kFrame);
  EXPECT_EQ(pc->height, 96u);
  EXPECT_EQ(pc->width, 320u);
  EXPECT_FALSE(pc->is_dense);

  // Every point re-projected through depth/camera_info lands on its own pixel.
  pcl::PointCloud<pcl::PointXYZRGB> cloud;
  pcl::fromROSMsg(*pc, cloud);
  double worst = 0;
  int finite = 0;
  const float* z = reinterpret_cast<const float*>(d->data.data());
  for (uint32_t v = 0; v < cloud.height; ++v)
    for (uint32_t u = 0; u < cloud.width; ++u) {
      const auto& p = cloud.at(u, v);
      ASSERT_TRUE(std::isfinite(p.z));
      EXPECT_FLOAT_EQ(p.z, z[v * 320 + u]);
      ++finite;
      worst = std::max({worst, std::abs(ci->P[0] * p.x / p.z + ci->P[2] - u),
                        std::abs(ci->P[5] * p.y / p.z + ci->P[6] - v)});
    }
  std::printf("re-projection of %d cloud points through depth/camera_info: worst %.2e px\n", finite,
              worst);
  EXPECT_LE(worst, 0.01);

  // The points' colours: the camera frame shrunk to the cloud's size (INTER_AREA of the 8-bit
  // image), within one level (they come from the network's input image, already resized);
  // a value differs only where the exact mean lies half-way between two levels (a tie, which
  // the two round to different sides).
  const auto in = make_image(t);
  const cv::Mat rgb(static_cast<int>(in->height), static_cast<int>(in->width), CV_8UC3,
                    in->data.data());
  cv::Mat small, rgb_f, mean;
  cv::resize(rgb, small, cv::Size(320, 96), 0, 0, cv::INTER_AREA);
  rgb.convertTo(rgb_f, CV_32FC3);
  cv::resize(rgb_f, mean, cv::Size(320, 96), 0, 0, cv::INTER_AREA);
  int colour_worst = 0;
  long differ = 0, differ_off_tie = 0;
  for (uint32_t v = 0; v < cloud.height; ++v)
    for (uint32_t u = 0; u < cloud.width; ++u) {
      const auto& p = cloud.at(u, v);
      const cv::Vec3b e = small.at<cv::Vec3b>(static_cast<int>(v), static_cast<int>(u));
      const cv::Vec3f m = mean.at<cv::Vec3f>(static_cast<int>(v), static_cast<int>(u));
      const int got[3] = {p.r, p.g, p.b};
      for (int c = 0; c < 3; ++c) {
        const int diff = got[c] - e[c];
        colour_worst = std::max(colour_worst, std::abs(diff));
        if (diff == 0) continue;
        ++differ;
        differ_off_tie += std::abs(m[c] - std::floor(m[c]) - 0.5) > 1e-3;
      }
    }
  std::printf("cloud colours against INTER_AREA of the frame: worst %d levels; %ld of %d values "
              "differ, %ld of them not at a tie\n", colour_worst, differ, 3 * 320 * 96,
              differ_off_tie);
  EXPECT_LE(colour_worst, 1);
  EXPECT_EQ(differ_off_tie, 0);
}

TEST_F(DepthNodeletTest, DecimationAndMaxDepthActOnTheCloudAndNeverClamp) {
  Latest<sensor_msgs::Image> depth;
  Latest<sensor_msgs::PointCloud2> points;
  depth.listen(*nh_, "/a/depth/image");
  points.listen(*nh_, "/a/depth/points");
  ASSERT_TRUE(reconfigure("a", {{"min_depth", 0.0}, {"max_depth", 0.0}}, {{"decimation", 1}}));
  const ros::Time t0 = next_stamp();
  publish("a", make_image(t0), make_info(t0));
  ASSERT_TRUE(spin_until([&] { return depth.at(t0) != nullptr; }, 60.0));
  std::vector<float> z(reinterpret_cast<const float*>(depth.at(t0)->data.data()),
                       reinterpret_cast<const float*>(depth.at(t0)->data.data()) + 320 * 96);
  std::vector<float> sorted = z;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double max_depth = sorted[sorted.size() / 2];  // half the points beyond

  ASSERT_TRUE(
      reconfigure("a", {{"min_depth", 0.0}, {"max_depth", max_depth}}, {{"decimation", 4}}));
  const ros::Time t1 = next_stamp();
  publish("a", make_image(t1), make_info(t1));  // same pixels: same depth
  ASSERT_TRUE(spin_until([&] { return points.at(t1) && depth.at(t1); }, 60.0));
  const auto pc = points.at(t1);
  ASSERT_EQ(pc->width, 80u);
  ASSERT_EQ(pc->height, 24u);
  EXPECT_FALSE(pc->is_dense);
  pcl::PointCloud<pcl::PointXYZ> cloud;
  pcl::fromROSMsg(*pc, cloud);
  const float* z1 = reinterpret_cast<const float*>(depth.at(t1)->data.data());
  int nan = 0, kept = 0;
  for (int i = 0; i < 24; ++i)
    for (int j = 0; j < 80; ++j) {
      const float want = z1[(4 * i) * 320 + 4 * j];
      const auto& p = cloud.at(j, i);
      if (want > max_depth) {
        EXPECT_TRUE(std::isnan(p.z)) << "beyond max_depth at " << i << "," << j;
        ++nan;
      } else {
        EXPECT_FLOAT_EQ(p.z, want);  // never clamped
        ++kept;
      }
    }
  EXPECT_GT(nan, 100);
  EXPECT_GT(kept, 100);
  ASSERT_TRUE(reconfigure("a", {{"min_depth", 0.0}, {"max_depth", 0.0}}, {{"decimation", 1}}));
}

// flip_confidence (dynamic): depth/confidence, 32FC1 at the depth's size in (0, 1], the
// input's header; min_confidence drops exactly the cloud points below it.
TEST_F(DepthNodeletTest, FlipConfidenceIsPublishedAndDropsTheCloudPointsBelowIt) {
  Latest<sensor_msgs::Image> confidence;
  Latest<sensor_msgs::PointCloud2> points;
  confidence.listen(*nh_, "/a/depth/confidence");
  points.listen(*nh_, "/a/depth/points");
  ASSERT_TRUE(reconfigure("a", {{"min_depth", 0.0}, {"max_depth", 0.0}, {"min_confidence", 0.0}},
                          {{"decimation", 1}}, {{"flip_confidence", true}}));
  const ros::Time t0 = next_stamp();
  publish("a", make_image(t0), make_info(t0));
  ASSERT_TRUE(spin_until([&] { return confidence.at(t0) != nullptr; }, 60.0));
  const auto c0 = confidence.at(t0);
  ASSERT_EQ(c0->encoding, "32FC1");
  ASSERT_EQ(c0->width, 320u);
  ASSERT_EQ(c0->height, 96u);
  EXPECT_EQ(c0->header.frame_id, kFrame);
  std::vector<float> c(reinterpret_cast<const float*>(c0->data.data()),
                       reinterpret_cast<const float*>(c0->data.data()) + 320 * 96);
  EXPECT_GT(*std::min_element(c.begin(), c.end()), 0.0f);
  EXPECT_LE(*std::max_element(c.begin(), c.end()), 1.0f);
  std::vector<float> sorted = c;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double threshold = sorted[sorted.size() / 2];
  ASSERT_LT(threshold, 1.0);

  ASSERT_TRUE(reconfigure("a", {{"min_confidence", threshold}}, {}));
  const ros::Time t1 = next_stamp();
  publish("a", make_image(t1), make_info(t1));  // the same pixels
  ASSERT_TRUE(spin_until([&] { return points.at(t1) && confidence.at(t1); }, 60.0));
  const float* c1 = reinterpret_cast<const float*>(confidence.at(t1)->data.data());
  pcl::PointCloud<pcl::PointXYZ> cloud;
  pcl::fromROSMsg(*points.at(t1), cloud);
  ASSERT_EQ(cloud.width, 320u);
  int wrong = 0, dropped = 0;
  for (int v = 0; v < 96; ++v)
    for (int u = 0; u < 320; ++u) {
      const bool gone = std::isnan(cloud.at(u, v).z);
      dropped += gone;
      wrong += gone != (c1[v * 320 + u] < threshold);
    }
  EXPECT_EQ(wrong, 0);
  EXPECT_NEAR(dropped / (320.0 * 96.0), 0.5, 0.01);
  std::printf("flip confidence: min %.3f, median %.3f; %d of %d points dropped below it\n",
              *std::min_element(c.begin(), c.end()), threshold, dropped, 320 * 96);
  ASSERT_TRUE(reconfigure("a", {{"min_confidence", 0.0}}, {}, {{"flip_confidence", false}}));
}

TEST_F(DepthNodeletTest, CropInputSizeFixedScaleAndTargetFrame) {
  tf2_ros::StaticTransformBroadcaster broadcaster;
  broadcast_b_base(broadcaster);
  Latest<sensor_msgs::Image> depth;
  Latest<sensor_msgs::CameraInfo> info;
  Latest<sensor_msgs::PointCloud2> points;
  depth.listen(*nh_, "/b/depth/image");
  info.listen(*nh_, "/b/depth/camera_info");
  points.listen(*nh_, "/b/depth/points");
  ros::Time t;
  ASSERT_TRUE(frame_to_b(
      &t, [&](const ros::Time& s) { return depth.at(s) && info.at(s) && points.at(s); }));
  const auto d = depth.at(t);
  EXPECT_EQ(d->width, 640u);  // the crop's size
  EXPECT_EQ(d->height, 160u);
  const auto ci = info.at(t);
  const auto in = make_info(t);
  EXPECT_EQ(ci->width, 640u);
  EXPECT_EQ(ci->height, 160u);
  EXPECT_DOUBLE_EQ(ci->K[0], in->K[0]);
  EXPECT_DOUBLE_EQ(ci->K[2], in->K[2]);
  EXPECT_DOUBLE_EQ(ci->K[5], in->K[5]);  // the crop starts at row 0
  // The value: exactly 2x the model's own inference on the cropped image at the crop's size.
  {
    rcvc_depth::core::DepthModel model = rcvc_depth::core::DepthModel::load(model_);
    model.eval();
    const auto in_image = make_image(t);
    const cv::Mat rgb(static_cast<int>(in_image->height), static_cast<int>(in_image->width),
                      CV_8UC3, const_cast<uint8_t*>(in_image->data.data()), in_image->step);
    torch::Tensor expected;
    {
      c10::InferenceMode guard;
      expected = model.infer(rgb(cv::Rect(0, 0, 640, 160)), rcvc_depth::core::ColorOrder::kRGB,
                             true)
                     .depth.squeeze();
    }
    const torch::Tensor got =
        torch::from_blob(const_cast<uint8_t*>(d->data.data()), {160, 640}, torch::kFloat32).clone();
    const double ratio = (got / expected).median().item<double>();
    const double err = (got - 2.0 * expected).abs().max().item<double>();
    std::printf("fixed scale 2: published / model's own depth, median %.6f, max |diff| %.2e\n",
                ratio, err);
    EXPECT_NEAR(ratio, 2.0, 1e-5);
    EXPECT_LT(err, 1e-5 * expected.max().item<double>() * 2.0);
  }
  const auto pc = points.at(t);
  EXPECT_EQ(pc->header.frame_id, "b_base");
  EXPECT_EQ(pc->header.stamp, t);
  pcl::PointCloud<pcl::PointXYZ> cloud;
  pcl::fromROSMsg(*pc, cloud);
  const float* zz = reinterpret_cast<const float*>(d->data.data());
  EXPECT_NEAR(cloud.at(10, 20).z, zz[20 * 640 + 10] + 1.5f, 1e-4);
}

TEST_F(DepthNodeletTest, BadInputIsNamedAndTheNextGoodFrameIsServed) {
  std::vector<std::string> errors;
  ros::Subscriber log =
      nh_->subscribe<rosgraph_msgs::Log>("/rosout", 100, [&](const rosgraph_msgs::LogConstPtr& m) {
        if (m->name == "/a/rcvc_depth" && m->level >= rosgraph_msgs::Log::ERROR)
          errors.push_back(m->msg);
      });
  Latest<sensor_msgs::Image> depth;
  depth.listen(*nh_, "/a/depth/image");
  ASSERT_TRUE(spin_until([&] { return log.getNumPublishers() > 0; }, 10.0));

  struct Bad {
    std::string what;  // expected in the error message
    std::function<void(sensor_msgs::Image&, sensor_msgs::CameraInfo&)> spoil;
  };
  const std::vector<Bad> bad = {
      {"unsupported encoding 'bayer_rggb8'",
       [](auto& im, auto&) {
         im.encoding = "bayer_rggb8";
         im.step = im.width;
         im.data.resize(im.step * im.height);
       }},
      {"image 320x96 does not match camera_info 640x192",
       [](auto& im, auto&) { im = *make_image(im.header.stamp, enc::RGB8, 320, 96); }},
      {"camera_info K has fx = 0",
       [](auto&, auto& ci) {
         ci.K.fill(0.0);
         ci.P.fill(0.0);
       }},
      {"step 100 is shorter than width x pixel size = 1920",
       [](auto& im, auto&) { im.step = 100; }},
      {"empty image",
       [](auto& im, auto&) {
         im.width = im.height = im.step = 0;
         im.data.clear();
       }},
  };
  for (const Bad& b : bad) {
    const ros::Time t = next_stamp();
    auto im = make_image(t);
    auto ci = make_info(t);
    b.spoil(*im, *ci);
    errors.clear();
    publish("a", im, ci);
    EXPECT_TRUE(spin_until(
        [&] {
          for (const auto& e : errors)
            if (e.find(b.what) != std::string::npos) return true;
          return false;
        },
        30.0))
        << "no error naming '" << b.what << "'";
    EXPECT_EQ(depth.at(t), nullptr) << b.what << ": a bad frame was published";
    const ros::Time good = next_stamp();
    publish("a", make_image(good), make_info(good));
    EXPECT_TRUE(spin_until([&] { return depth.at(good) != nullptr; }, 60.0))
        << "no depth for the good frame after " << b.what;
  }
  // Other supported encodings: gray and 16-bit.
  for (const std::string& e : {enc::MONO8, enc::BGRA16, enc::RGB16, enc::BGRA8}) {
    const ros::Time t = next_stamp();
    publish("a", make_image(t, e), make_info(t));
    EXPECT_TRUE(spin_until([&] { return depth.at(t) != nullptr; }, 60.0)) << e;
  }
}

TEST_F(DepthNodeletTest, SlowModelDropsOldFramesServesTheNewestAndCountsDrops) {
  Latest<sensor_msgs::Image> depth;
  depth.listen(*nh_, "/a/depth/image");
  std::map<std::string, std::string> diag;
  ros::Subscriber ds = nh_->subscribe<diagnostic_msgs::DiagnosticArray>(
      "/diagnostics", 10, [&](const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
        for (const auto& s : m->status)
          if (s.name.rfind("a/rcvc_depth: ", 0) == 0) {  // "<node name less the />: <task>"
            diag.clear();
            for (const auto& kv : s.values) diag[kv.key] = kv.value;
          }
      });
  std::vector<ros::Time> sent;
  for (int i = 0; i < 15; ++i) {
    const ros::Time t = next_stamp();
    sent.push_back(t);
    publish("a", make_image(t), make_info(t));
    ros::WallDuration(0.003).sleep();
  }
  ASSERT_TRUE(spin_until([&] { return depth.at(sent.back()) != nullptr; }, 60.0))
      << "the newest frame was not served";
  int served = 0;
  for (const auto& t : sent) served += depth.at(t) != nullptr;
  std::printf("15 frames in 45 ms: %d served, %d dropped\n", served, 15 - served);
  EXPECT_LT(served, 15);
  diag.clear();
  ASSERT_TRUE(spin_until([&] { return diag.count("dropped frames (model busy)") > 0; }, 10.0));
  EXPECT_GT(std::stol(diag["dropped frames (model busy)"]), 0);
  EXPECT_EQ(diag["scale mode"], "none (model card: metric)");
  EXPECT_EQ(diag["frames without metric scale (not on depth/image, depth/points)"], "0");
  // The test's stamps are from 2023 (next_stamp), this node's clock is the wall clock: the
  // diagnostic says the clocks differ instead of printing a latency of years.
  EXPECT_EQ(diag["latency now - stamp (ms)"].rfind("n/a: image stamps are ", 0), 0u)
      << diag["latency now - stamp (ms)"];
  EXPECT_GT(std::stod(diag["inference (ms)"]) + std::stod(diag["frames out"]), 0.0);
  // The warm-up ran every convolution at the model's size before the first frame: the
  // frames (640x192, resized to 320x96) made no kernel choice of their own.
  EXPECT_GT(std::stod(diag["warm-up (ms)"]), 0.0);
  EXPECT_EQ(diag["convolution sizes first met by frames"], "0");
  for (const char* key : {"input rate (Hz)", "output rate (Hz)", "latency now - stamp (ms)",
                          "scale", "rejected frames (bad input)"})
    EXPECT_EQ(diag.count(key), 1u) << key;
}

// A transport whose plugin is not installed (Debian ships raw only; `compressed` is what
// users name): image_transport throws from subscribeCamera inside the connection
// callback, which used to abort the process. Now: a named error, raw instead, depth served.
// The node is also given no ~model: it loads the shipped metric default from the package.
TEST_F(DepthNodeletTest, MissingTransportPluginIsNamedAndRawServesTheDepth) {
  const std::string log = tmp_ + "/c.log";
  ros::param::del("/c/rcvc_depth/model");  // private params outlive a node on the master
  const pid_t pid = spawn({"__name:=rcvc_depth", "__ns:=/c", "image:=cam/image_raw",
                           "_num_threads:=1", "_image_transport:=no_such_transport"},
                          log);
  ros::Publisher image = nh_->advertise<sensor_msgs::Image>("/c/cam/image_raw", 5);
  ros::Publisher info = nh_->advertise<sensor_msgs::CameraInfo>("/c/cam/camera_info", 5);
  Latest<sensor_msgs::Image> depth;
  depth.listen(*nh_, "/c/depth/image");  // the first subscriber: the node subscribes now
  ASSERT_TRUE(spin_until(
      [&] { return image.getNumSubscribers() > 0 && info.getNumSubscribers() > 0; }, 90.0))
      << "node c never subscribed to the camera:\n"
      << rcvc_test::read_bytes(log);
  bool served = false;
  for (int attempt = 0; attempt < 5 && !served; ++attempt) {
    const ros::Time t = next_stamp();
    info.publish(make_info(t));
    image.publish(make_image(t));
    served = spin_until([&] { return depth.at(t) != nullptr; }, 10.0);
  }
  EXPECT_TRUE(served) << rcvc_test::read_bytes(log);
  EXPECT_EQ(waitpid(pid, nullptr, WNOHANG), 0) << "depth_node died:\n" << rcvc_test::read_bytes(log);
  EXPECT_NE(rcvc_test::read_bytes(log).find("image_transport 'no_such_transport' cannot be loaded"),
            std::string::npos)
      << rcvc_test::read_bytes(log);
  stop(pid);  // INFO goes to stdout, which a file buffers until the process ends
  EXPECT_NE(rcvc_test::read_bytes(log).find("no ~model given: using the shipped metric default '"),
            std::string::npos)
      << rcvc_test::read_bytes(log);
  EXPECT_NE(rcvc_test::read_bytes(log).find("/models/default_metric.rcvc'"), std::string::npos)
      << rcvc_test::read_bytes(log);
}

// REP 118: 32FC1 depth is metres. A relative model's depth (card: not metric) must not
// reach depth/image or depth/points: with scale_mode none it goes to depth_relative/image
// when asked by name, and with camera_height nothing metric leaves before a valid fit.
TEST_F(DepthNodeletTest, RelativeDepthNeverReachesTheMetricTopics) {
  struct Node {
    std::string ns, log;
    pid_t pid;
  };
  std::vector<Node> nodes;
  nodes.push_back({"d", tmp_ + "/d.log",
                   spawn({"__name:=rcvc_depth", "__ns:=/d", "image:=cam/image_raw",
                          "_model:=" + relative_model_, "_num_threads:=1",
                          "_publish_relative:=true"},
                         tmp_ + "/d.log")});
  // A random network's depth is nearly constant: a wall facing the camera, never a road.
  nodes.push_back({"e", tmp_ + "/e.log",
                   spawn({"__name:=rcvc_depth", "__ns:=/e", "image:=cam/image_raw",
                          "_model:=" + relative_model_, "_num_threads:=1",
                          "_scale_mode:=camera_height"},
                         tmp_ + "/e.log")});
  std::map<std::string, std::map<std::string, std::string>> diag;
  std::map<std::string, std::pair<int, std::string>> summary;
  ros::Subscriber ds = nh_->subscribe<diagnostic_msgs::DiagnosticArray>(
      "/diagnostics", 10, [&](const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
        for (const auto& st : m->status)
          for (const char* ns : {"d", "e"})
            if (st.name.rfind(std::string(ns) + "/rcvc_depth: ", 0) == 0) {
              diag[ns].clear();
              for (const auto& kv : st.values) diag[ns][kv.key] = kv.value;
              summary[ns] = {st.level, st.message};
            }
      });
  std::map<std::string, Latest<sensor_msgs::Image>> depth, relative, color;
  std::map<std::string, Latest<sensor_msgs::PointCloud2>> points;
  Latest<sensor_msgs::CameraInfo> relative_info;
  std::map<std::string, ros::Publisher> image, info;
  for (const auto& n : nodes) {
    image[n.ns] = nh_->advertise<sensor_msgs::Image>("/" + n.ns + "/cam/image_raw", 5);
    info[n.ns] = nh_->advertise<sensor_msgs::CameraInfo>("/" + n.ns + "/cam/camera_info", 5);
    depth[n.ns].listen(*nh_, "/" + n.ns + "/depth/image");
    points[n.ns].listen(*nh_, "/" + n.ns + "/depth/points");
    color[n.ns].listen(*nh_, "/" + n.ns + "/depth/image_color");
  }
  relative["d"].listen(*nh_, "/d/depth_relative/image");
  relative_info.listen(*nh_, "/d/depth_relative/camera_info");

  const int kFrames = 3;
  for (const auto& n : nodes) {
    ASSERT_TRUE(spin_until(
        [&] { return image[n.ns].getNumSubscribers() > 0 && info[n.ns].getNumSubscribers() > 0; },
        90.0))
        << "node " << n.ns << " never subscribed to the camera:\n"
        << rcvc_test::read_bytes(n.log);
  }
  std::vector<ros::Time> sent;
  for (int i = 0; i < kFrames; ++i) {
    const ros::Time t = next_stamp();
    sent.push_back(t);
    for (const auto& n : nodes) {
      info[n.ns].publish(make_info(t));
      image[n.ns].publish(make_image(t));
    }
    // Each frame's colour view (published after the depth would be) says it was processed.
    ASSERT_TRUE(spin_until(
        [&] { return color["d"].at(t) && color["e"].at(t) && relative["d"].at(t); }, 60.0))
        << rcvc_test::read_bytes(nodes[0].log) << rcvc_test::read_bytes(nodes[1].log);
  }
  ros::WallDuration(0.5).sleep();
  ros::spinOnce();
  for (const auto& n : nodes)
    for (const auto& t : sent) {
      EXPECT_EQ(depth[n.ns].at(t), nullptr) << n.ns << ": relative depth on depth/image";
      EXPECT_EQ(points[n.ns].at(t), nullptr) << n.ns << ": relative depth on depth/points";
    }

  // depth_relative/image: the model's own units, unscaled, with its camera_info.
  rcvc_depth::core::DepthModel model = rcvc_depth::core::DepthModel::load(relative_model_);
  model.eval();
  const auto in = make_image(sent[0]);
  cv::Mat rgb(static_cast<int>(in->height), static_cast<int>(in->width), CV_8UC3,
              const_cast<uint8_t*>(in->data.data()), in->step);
  torch::Tensor expected;
  {
    c10::InferenceMode guard;
    expected = model.infer(rgb, rcvc_depth::core::ColorOrder::kRGB, false).depth.squeeze();
  }
  const auto r = relative["d"].at(sent[0]);
  ASSERT_EQ(r->encoding, enc::TYPE_32FC1);
  ASSERT_EQ(r->width, 320u);
  ASSERT_EQ(r->height, 96u);
  ASSERT_NE(relative_info.at(sent[0]), nullptr);
  EXPECT_EQ(relative_info.at(sent[0])->width, 320u);
  const torch::Tensor got =
      torch::from_blob(const_cast<uint8_t*>(r->data.data()), {96, 320}, torch::kFloat32).clone();
  const double err = (got - expected).abs().max().item<double>();
  std::printf("depth_relative/image vs the model's own inference: max |diff| %.2e (depth %.3f..%.3f)\n",
              err, got.min().item<double>(), got.max().item<double>());
  EXPECT_LE(err, 1e-4);

  ASSERT_TRUE(spin_until(
      [&] {
        return diag["d"].count("frames out") && std::stol(diag["d"]["frames out"]) >= kFrames &&
               diag["e"].count("frames out") && std::stol(diag["e"]["frames out"]) >= kFrames;
      },
      10.0));
  const std::string withheld = "frames without metric scale (not on depth/image, depth/points)";
  EXPECT_EQ(diag["d"][withheld], std::to_string(kFrames));
  EXPECT_EQ(diag["e"][withheld], std::to_string(kFrames));
  EXPECT_EQ(diag["d"]["relative depth"], "depth_relative/image");
  EXPECT_EQ(diag["e"]["ground fits valid"], "0");
  EXPECT_EQ(summary["d"].first, diagnostic_msgs::DiagnosticStatus::WARN);
  EXPECT_NE(summary["d"].second.find("publish_relative"), std::string::npos) << summary["d"].second;
  EXPECT_EQ(summary["e"].first, diagnostic_msgs::DiagnosticStatus::WARN);
  EXPECT_NE(summary["e"].second.find("no valid ground fit yet"), std::string::npos)
      << summary["e"].second;
  EXPECT_NE(rcvc_test::read_bytes(nodes[0].log).find("depth/image and depth/points (metres) are not published"),
            std::string::npos)
      << rcvc_test::read_bytes(nodes[0].log);
  for (const auto& n : nodes) stop(n.pid);
}

// dynamic_reconfigure acts on the next frame: scale_factor 2 -> 3 makes the same image's
// depth 1.5x; voxel_leaf 0 -> 1/16 m turns depth/points into one point per occupied cell
// of the organized cloud the same frame gave just before (cells counted here); the colour
// range: color_auto off with a range nearer than every pixel paints every valid pixel the
// warmest colour, one farther than every pixel the coolest, and the frame's own 2 % / 98 %
// depth percentiles (computed here) give exactly the image color_auto gave that frame.
TEST_F(DepthNodeletTest, RuntimeReconfigureOfScaleFactorVoxelLeafAndColourRange) {
  tf2_ros::StaticTransformBroadcaster broadcaster;
  broadcast_b_base(broadcaster);
  Latest<sensor_msgs::Image> depth, color;
  Latest<sensor_msgs::PointCloud2> points;
  depth.listen(*nh_, "/b/depth/image");
  color.listen(*nh_, "/b/depth/image_color");
  points.listen(*nh_, "/b/depth/points");
  auto frame = [&](ros::Time* t) {
    return frame_to_b(t, [&](const ros::Time& s) {
      return depth.at(s) && points.at(s) && color.at(s);
    });
  };
  auto floats = [](const sensor_msgs::Image& m) {
    return torch::from_blob(const_cast<uint8_t*>(m.data.data()), {int64_t(m.height), int64_t(m.width)},
                            torch::kFloat32)
        .clone();
  };
  ros::Time t1, t2, t3;
  ASSERT_TRUE(frame(&t1));
  ASSERT_TRUE(reconfigure("b", {{"scale_factor", 3.0}}, {}));
  ASSERT_TRUE(frame(&t2));
  ASSERT_TRUE(reconfigure("b", {{"voxel_leaf", 0.0625}}, {}));  // 1/16: PCL's 1/leaf is exact
  ASSERT_TRUE(frame(&t3));
  ASSERT_TRUE(reconfigure("b", {{"scale_factor", 2.0}, {"voxel_leaf", 0.0}}, {}));  // as before

  // The colour range. Percentiles as the README words them (2..98 %): the valid depths
  // sorted, the elements at floor(p (n - 1)).
  std::vector<float> valid;
  {
    const sensor_msgs::Image& m = *depth.at(t1);
    const float* d = reinterpret_cast<const float*>(m.data.data());
    for (size_t i = 0; i < size_t(m.width) * m.height; ++i)
      if (std::isfinite(d[i]) && d[i] > 0) valid.push_back(d[i]);
  }
  ASSERT_FALSE(valid.empty());
  std::sort(valid.begin(), valid.end());
  const double p2 = valid[size_t(0.02 * (valid.size() - 1))];
  const double p98 = valid[size_t(0.98 * (valid.size() - 1))];
  ros::Time t4, t5, t6;
  ASSERT_TRUE(reconfigure("b", {{"color_min_depth", 500.0}, {"color_max_depth", 1000.0}}, {},
                          {{"color_auto", false}}));
  ASSERT_TRUE(frame(&t4));
  ASSERT_TRUE(reconfigure("b", {{"color_min_depth", 0.01}, {"color_max_depth", 0.02}}, {}));
  ASSERT_TRUE(frame(&t5));
  ASSERT_TRUE(reconfigure("b", {{"color_min_depth", p2}, {"color_max_depth", p98}}, {}));
  ASSERT_TRUE(frame(&t6));
  ASSERT_TRUE(reconfigure("b", {{"color_min_depth", 1.0}, {"color_max_depth", 50.0}}, {},
                          {{"color_auto", true}}));  // as before
  // Distinct colours among a colour image's pixels whose depth is valid (all are, here).
  auto colours = [&](const ros::Time& t) {
    const sensor_msgs::Image& m = *color.at(t);
    std::set<std::array<uint8_t, 3>> c;
    for (size_t i = 0; i < size_t(m.width) * m.height; ++i)
      c.insert({m.data[3 * i], m.data[3 * i + 1], m.data[3 * i + 2]});
    return c;
  };
  const auto near = colours(t4), far = colours(t5), auto_colours = colours(t1);
  std::printf("reconfigure: colours with a range nearer than the scene %zu, farther %zu, auto "
              "%zu; p2 %.4f p98 %.4f m\n",
              near.size(), far.size(), auto_colours.size(), p2, p98);
  EXPECT_EQ(valid.size(), size_t(depth.at(t1)->width) * depth.at(t1)->height);
  EXPECT_EQ(color.at(t1)->encoding, "bgr8");
  EXPECT_EQ(near.size(), 1u);
  EXPECT_EQ(far.size(), 1u);
  EXPECT_NE(near, far);
  EXPECT_GT(auto_colours.size(), 50u);
  EXPECT_EQ(depth.at(t6)->data, depth.at(t1)->data);  // the same frame's depth again
  EXPECT_EQ(color.at(t6)->data, color.at(t1)->data);  // fixed range = the auto range

  const torch::Tensor d1 = floats(*depth.at(t1)), d2 = floats(*depth.at(t2));
  const double ratio = (d2 / d1).median().item<double>();
  const double spread = ((d2 / d1) - 1.5).abs().max().item<double>();
  pcl::PointCloud<pcl::PointXYZ> organized, voxels;
  pcl::fromROSMsg(*points.at(t2), organized);
  pcl::fromROSMsg(*points.at(t3), voxels);
  std::set<std::array<int, 3>> cells;
  for (const auto& p : organized) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z)) continue;
    cells.insert({int(std::floor(p.x * 16.0f)), int(std::floor(p.y * 16.0f)), int(std::floor(p.z * 16.0f))});
  }
  std::set<std::array<int, 3>> voxel_cells;
  for (const auto& p : voxels)
    voxel_cells.insert({int(std::floor(p.x * 16.0f)), int(std::floor(p.y * 16.0f)), int(std::floor(p.z * 16.0f))});
  std::printf("reconfigure: depth ratio %.6f (max |ratio - 1.5| %.1e); organized %ux%u -> %ux%u "
              "voxel points, %zu occupied cells, %zu cells among the voxel points\n",
              ratio, spread, points.at(t2)->width, points.at(t2)->height, points.at(t3)->width,
              points.at(t3)->height, cells.size(), voxel_cells.size());
  EXPECT_NEAR(ratio, 1.5, 1e-6);
  EXPECT_LT(spread, 1e-5);
  EXPECT_EQ(points.at(t2)->height, 160u);  // organized before
  EXPECT_EQ(points.at(t3)->height, 1u);    // unorganized after
  EXPECT_EQ(voxels.size(), cells.size());
  EXPECT_EQ(voxel_cells, cells);  // one point in each occupied cell (its centroid)
}

TEST_F(DepthNodeletTest, MissingModelIsAFatalErrorNamingThePath) {
  const std::string missing = tmp_ + "/no_such_model.rcvc";
  const std::string log = tmp_ + "/missing.log";
  const pid_t pid = spawn({"__name:=missing_model", "_model:=" + missing}, log);
  const int rc = wait_exit(pid, 60.0);
  if (rc == -1) stop(pid);
  EXPECT_EQ(rc, 1);
  const std::string text = rcvc_test::read_bytes(log);
  EXPECT_NE(text.find("cannot load model '" + missing + "'"), std::string::npos) << text;
  EXPECT_NE(text.find("FATAL"), std::string::npos) << text;
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_depth_nodelet");
  return RUN_ALL_TESTS();
}
