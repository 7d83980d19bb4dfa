// rcvc_bag_extract (issue 17): a rendered bag extracts to the images, poses and intrinsics
// rcvc_synth wrote beside it; the options select the frames they say; a distorted camera
// comes out rectified (dot centres against the pinhole projection, a hand-written
// distortion model as the reference); the six real KITTI odometry frames, as a bag with
// their poses as TF, extract and fine-tune with the photometric loss going down; every
// bad input is a named error that leaves nothing behind.
#include <gtest/gtest.h>
#include <rosbag/bag.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>
#include <tf2_msgs/TFMessage.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/ros/bag_extract.h"
#include "rcvc_depth/core/kitti/drive.h"
#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/ros/synth_bag_writer.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
using rcvc_depth::ros_layer::BagExtractError;
using rcvc_depth::ros_layer::BagExtractOptions;
using rcvc_depth::ros_layer::BagExtractSummary;
using rcvc_depth::ros_layer::extract_bags;
using rcvc_depth::ros_layer::transform_msg;
using rcvc_test::run;

namespace {

const fs::path kRoot = rcvc_test::temp_path("bagx");

std::vector<std::vector<double>> read_rows(const fs::path& path) {
  std::ifstream in(path);
  std::vector<std::vector<double>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream is(line);
    std::vector<double> r;
    double x;
    while (is >> x) r.push_back(x);
    if (!r.empty()) rows.push_back(r);
  }
  return rows;
}

size_t count_lines(const fs::path& path) { return read_rows(path).size(); }

// The line of calib_cam_to_cam.txt that starts with `key`, as numbers (empty: none).
std::vector<double> calib_values(const fs::path& calib, const std::string& key) {
  return fs::exists(calib) ? rcvc_depth::core::kitti::calib_values(calib.string(), key)
                           : std::vector<double>{};
}

// Nothing left of a failed extraction: neither the output nor a partial folder.
void expect_nothing_written(const fs::path& out) {
  EXPECT_FALSE(fs::exists(out)) << out;
  for (const auto& e : fs::directory_iterator(out.parent_path()))
    EXPECT_EQ(e.path().filename().string().find(out.filename().string() + ".partial"),
              std::string::npos)
        << e.path();
}

// The error extract_bags throws (empty when it succeeds).
std::string extract_error(const BagExtractOptions& o) {
  try {
    extract_bags(o);
  } catch (const BagExtractError& e) {
    return e.what();
  }
  return "";
}

struct Frame {
  double t;  // seconds after the bag's epoch
  int width = 64, height = 48;
  std::string encoding = "rgb8";
  bool info = true;
  bool tf = true;
};

constexpr double kEpoch = 1700000000.0;
// Stamps at whole nanoseconds after kEpoch (a double near 1.7e9 s holds 1e-7 s at best).
ros::Time stamp_at(double t) { return ros::Time(uint32_t(kEpoch), 0) + ros::Duration(t); }

sensor_msgs::CameraInfo camera_info(const ros::Time& stamp, int w, int h, double fx, double fy,
                                    double cx, double cy) {
  sensor_msgs::CameraInfo info;
  info.header.stamp = stamp;
  info.header.frame_id = "cam";
  info.width = w;
  info.height = h;
  info.distortion_model = "plumb_bob";
  info.D.assign(5, 0.0);
  info.K = {fx, 0, cx, 0, fy, cy, 0, 0, 1};
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  info.P = {fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0};
  return info;
}


// A mono8 image message of a continuous CV_8UC1 image.
sensor_msgs::Image mono8_msg(const ros::Time& stamp, const std::string& frame, const cv::Mat& gray) {
  sensor_msgs::Image m;
  m.header.stamp = stamp;
  m.header.frame_id = frame;
  m.width = gray.cols;
  m.height = gray.rows;
  m.encoding = "mono8";
  m.step = gray.cols;
  m.data.assign(gray.data, gray.data + gray.total());
  return m;
}

// A small bag on /camera/image_raw + /camera/camera_info + /tf (odom -> cam, 1 m a frame
// along z): the test of each bad input changes one thing.
void write_bag(const fs::path& path, const std::vector<Frame>& frames) {
  rosbag::Bag bag(path.string(), rosbag::bagmode::Write);
  for (const Frame& f : frames) {
    const ros::Time stamp = stamp_at(f.t);
    sensor_msgs::Image img;
    img.header.stamp = stamp;
    img.header.frame_id = "cam";
    img.width = f.width;
    img.height = f.height;
    img.encoding = f.encoding;
    const int bpp = f.encoding == "mono8" || f.encoding == "bayer_rggb8" ? 1 : 3;
    img.step = f.width * bpp;
    img.data.assign(size_t(img.step) * f.height, uint8_t(int(f.t * 10) % 200 + 20));
    if (f.tf) {
      tf2_msgs::TFMessage tf;
      Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
      T.translation() = Eigen::Vector3d(0, 0, f.t * 10);
      tf.transforms.push_back(transform_msg(T, stamp, "odom", "cam"));
      bag.write("/tf", stamp, tf);
    }
    bag.write("/camera/image_raw", stamp, img);
    if (f.info) {
      bag.write("/camera/camera_info", stamp,
                camera_info(stamp, f.width, f.height, 50, 50, f.width / 2.0, f.height / 2.0));
    }
  }
  bag.close();
}

std::vector<Frame> stream(int n, double period = 0.1) {
  std::vector<Frame> v;
  for (int i = 0; i < n; ++i) {
    Frame f;
    f.t = i * period;
    v.push_back(f);
  }
  return v;
}

class BagExtract : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    fs::remove_all(kRoot);
    fs::create_directories(kRoot);
    // Two rendered drives and their bags (same stamps in both: two recordings).
    std::string log;
    ASSERT_EQ(run(std::string(RCVC_SYNTH_BIN) + " --out " + (kRoot / "synth").string() +
                      " --drives 2 --test-drives 0 --frames 14 --width 320 --height 96 --bag",
                  &log),
              0)
        << log;
  }
  static void TearDownTestSuite() { fs::remove_all(kRoot); }

  static std::vector<std::string> synth_bags() {
    return {(kRoot / "synth/bags/2026_01_01_drive_0001_sync.bag").string(),
            (kRoot / "synth/bags/2026_01_01_drive_0002_sync.bag").string()};
  }
  static BagExtractOptions options(const std::string& name, std::vector<std::string> bags) {
    BagExtractOptions o;
    o.bags = std::move(bags);
    o.out = (kRoot / name).string();
    return o;
  }
};

}  // namespace

TEST_F(BagExtract, RenderedBagsGiveBackTheRenderedImagesPosesAndIntrinsics) {
  BagExtractOptions o = options("roundtrip", synth_bags());
  o.val_fraction = 0;
  o.date = "2026_01_01";  // the folder names rcvc_synth used, so paths compare one to one
  const BagExtractSummary s = extract_bags(o);
  EXPECT_EQ(s.drives, 2);
  EXPECT_EQ(s.frames_written, 28u);
  EXPECT_TRUE(s.poses);
  EXPECT_FALSE(s.rectified);
  EXPECT_EQ(s.train_entries, 24u);  // 12 snippets a drive (not the first and last frame)
  const fs::path a = kRoot / "synth/2026_01_01", b = kRoot / "roundtrip/2026_01_01";
  double worst_pose = 0;
  for (const char* drive : {"2026_01_01_drive_0001_sync", "2026_01_01_drive_0002_sync"}) {
    for (int i = 0; i < 14; ++i) {
      char name[32];
      std::snprintf(name, sizeof(name), "%010d.png", i);
      const fs::path pa = a / drive / "image_02/data" / name, pb = b / drive / "image_02/data" / name;
      const cv::Mat ia = cv::imread(pa.string(), cv::IMREAD_UNCHANGED);
      const cv::Mat ib = cv::imread(pb.string(), cv::IMREAD_UNCHANGED);
      ASSERT_FALSE(ib.empty()) << pb;
      ASSERT_EQ(ia.size(), ib.size());
      ASSERT_EQ(ia.type(), ib.type());
      EXPECT_EQ(cv::norm(ia, ib, cv::NORM_INF), 0.0) << pb;
      EXPECT_EQ(rcvc_test::read_bytes(pa), rcvc_test::read_bytes(pb)) << "PNG bytes differ: " << pb;
    }
    const auto pa = read_rows(a / drive / "poses.txt"), pb = read_rows(b / drive / "poses.txt");
    ASSERT_EQ(pa.size(), 14u);
    ASSERT_EQ(pb.size(), 14u);
    for (size_t i = 0; i < pa.size(); ++i)
      for (size_t k = 0; k < 12; ++k) worst_pose = std::max(worst_pose, std::abs(pa[i][k] - pb[i][k]));
    EXPECT_EQ(count_lines(b / drive / "image_02/timestamps.txt"), 14u);
  }
  EXPECT_LE(worst_pose, 1e-6);
  for (const char* key : {"P_rect_02", "S_rect_02"}) {
    const auto ca = calib_values(a / "calib_cam_to_cam.txt", key);
    const auto cb = calib_values(b / "calib_cam_to_cam.txt", key);
    ASSERT_EQ(ca.size(), cb.size()) << key;
    ASSERT_FALSE(ca.empty()) << key;
    for (size_t k = 0; k < ca.size(); ++k) EXPECT_NEAR(ca[k], cb[k], 1e-9) << key << " " << k;
  }
  EXPECT_EQ(count_lines(kRoot / "roundtrip/splits/bag/train_files.txt"), 24u);
}

TEST_F(BagExtract, OptionsSelectTheFramesTheySay) {
  {  // every 2nd frame of 14: 7 a drive
    BagExtractOptions o = options("every", synth_bags());
    o.every = 2;
    o.val_fraction = 0;
    const BagExtractSummary s = extract_bags(o);
    EXPECT_EQ(s.frames_written, 14u);
    EXPECT_EQ(s.not_every, 14u);
  }
  {  // 0.25 .. 0.85 s of a 10 Hz stream: frames 3..8 of each drive (each bag starts at 0)
    BagExtractOptions o = options("range", {synth_bags()[0]});
    o.start = 0.25;
    o.end = 0.85;
    o.val_fraction = 0;
    const BagExtractSummary s = extract_bags(o);
    EXPECT_EQ(s.frames_written, 6u);
    EXPECT_EQ(s.outside_range, 8u);
  }
  {  // min-distance: every kept step at least that far, and about that far
    const auto poses =
        read_rows(kRoot / "synth/2026_01_01/2026_01_01_drive_0001_sync/poses.txt");
    const double step = std::hypot(poses[1][3] - poses[0][3], poses[1][11] - poses[0][11]);
    ASSERT_GT(step, 0.05);
    BagExtractOptions o = options("distance", {synth_bags()[0]});
    o.min_distance = 2.5 * step;
    o.val_fraction = 0;
    const BagExtractSummary s = extract_bags(o);
    const auto kept =
        read_rows(kRoot / "distance" / s.date / (s.date + "_drive_0001_sync") / "poses.txt");
    double path = 0;  // the drive's length, frame to frame
    for (size_t i = 1; i < poses.size(); ++i)
      path += std::sqrt(std::pow(poses[i][3] - poses[i - 1][3], 2) +
                        std::pow(poses[i][7] - poses[i - 1][7], 2) +
                        std::pow(poses[i][11] - poses[i - 1][11], 2));
    ASSERT_GE(kept.size(), 3u);
    EXPECT_LE(kept.size(), size_t(path / o.min_distance) + 1);
    EXPECT_LT(kept.size(), 14u / 2);
    EXPECT_EQ(s.too_close + kept.size(), 14u);
    for (size_t i = 1; i < kept.size(); ++i) {
      const double d = std::sqrt(std::pow(kept[i][3] - kept[i - 1][3], 2) +
                                 std::pow(kept[i][7] - kept[i - 1][7], 2) +
                                 std::pow(kept[i][11] - kept[i - 1][11], 2));
      EXPECT_GE(d, o.min_distance - 1e-9) << i;
      EXPECT_LT(d, o.min_distance + 1.5 * step) << i;
    }
  }
  {  // a 2 s pause: two drives; a 4-frame piece after it is too short to hold out anything
    std::vector<Frame> f = stream(10);
    for (Frame& x : stream(6)) {
      x.t += 3.0;
      f.push_back(x);
    }
    write_bag(kRoot / "gap.bag", f);
    BagExtractOptions o = options("gap", {(kRoot / "gap.bag").string()});
    o.val_fraction = 0.3;
    const BagExtractSummary s = extract_bags(o);
    EXPECT_EQ(s.drives, 2);
    EXPECT_NEAR(s.gap, 0.3, 1e-6);  // 3x the median period
    EXPECT_EQ(s.frames_written, 16u);
    // drive 1: 10 frames, 3 held out -> train 1..5, val 8; drive 2: 6 frames, 2 -> none held out
    EXPECT_EQ(s.train_entries, 5u + 4u);
    EXPECT_EQ(s.val_entries, 1u);
    EXPECT_EQ(count_lines(kRoot / "gap/splits/bag/val_files.txt"), 1u);
  }
}

TEST_F(BagExtract, ADistortedCameraIsRectifiedOntoItsPinholeProjection) {
  // Dots at known camera-frame points, drawn where a plumb_bob camera (the model written
  // out here, Brown-Conrady as ROS defines it) sees them; after extraction each dot's
  // centroid must sit at the ideal pinhole projection through P.
  const int W = 320, H = 240;
  const double fx = 200, fy = 200, cx = 160, cy = 120;
  const double k1 = -0.28, k2 = 0.07, p1 = 0.001, p2 = -0.0015, k3 = 0;
  std::vector<Eigen::Vector3d> points;
  for (int i = -3; i <= 3; ++i)
    for (int j = -2; j <= 2; ++j) points.emplace_back(0.22 * i, 0.2 * j, 1.0);
  cv::Mat img(H, W, CV_32FC1, cv::Scalar(0));
  for (const auto& X : points) {
    const double x = X.x() / X.z(), y = X.y() / X.z(), r2 = x * x + y * y;
    const double radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
    const double xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    const double yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    const double u = fx * xd + cx, v = fy * yd + cy;
    for (int dv = -6; dv <= 6; ++dv)
      for (int du = -6; du <= 6; ++du) {
        const int uu = int(std::round(u)) + du, vv = int(std::round(v)) + dv;
        if (uu < 0 || vv < 0 || uu >= W || vv >= H) continue;
        const double d2 = std::pow(uu - u, 2) + std::pow(vv - v, 2);
        img.at<float>(vv, uu) += float(255.0 * std::exp(-d2 / (2 * 1.5 * 1.5)));
      }
  }
  cv::Mat img8;
  img.convertTo(img8, CV_8UC1);
  {
    rosbag::Bag bag((kRoot / "distorted.bag").string(), rosbag::bagmode::Write);
    for (int i = 0; i < 3; ++i) {
      const ros::Time stamp = stamp_at(0.1 * i);
      const sensor_msgs::Image m = mono8_msg(stamp, "cam", img8);
      sensor_msgs::CameraInfo info = camera_info(stamp, W, H, fx, fy, cx, cy);
      info.D = {k1, k2, p1, p2, k3};
      bag.write("/camera/image_raw", stamp, m);
      bag.write("/camera/camera_info", stamp, info);
    }
  }
  BagExtractOptions o = options("rectified", {(kRoot / "distorted.bag").string()});
  o.val_fraction = 0;
  const BagExtractSummary s = extract_bags(o);
  EXPECT_TRUE(s.rectified);
  EXPECT_FALSE(s.poses);
  EXPECT_DOUBLE_EQ(s.camera.fx, fx);
  const cv::Mat out = cv::imread(
      (kRoot / "rectified" / s.date / (s.date + "_drive_0001_sync") / "image_02/data/0000000000.png")
          .string(),
      cv::IMREAD_GRAYSCALE);
  ASSERT_EQ(out.size(), cv::Size(W, H));
  double worst = 0, worst_unrectified = 0;
  for (const auto& X : points) {
    const double u = fx * X.x() / X.z() + cx, v = fy * X.y() / X.z() + cy;
    auto centroid_error = [&](const cv::Mat& im) {
      double sw = 0, su = 0, sv = 0;
      for (int vv = int(v) - 7; vv <= int(v) + 7; ++vv)
        for (int uu = int(u) - 7; uu <= int(u) + 7; ++uu) {
          if (uu < 0 || vv < 0 || uu >= W || vv >= H) continue;
          const double w = im.at<uint8_t>(vv, uu);
          sw += w;
          su += w * uu;
          sv += w * vv;
        }
      return sw > 0 ? std::hypot(su / sw - u, sv / sw - v) : 99.0;
    };
    worst = std::max(worst, centroid_error(out));
    worst_unrectified = std::max(worst_unrectified, centroid_error(img8));
  }
  std::printf("dot centres: %.3f px from the pinhole projection rectified, %s before\n", worst,
              worst_unrectified >= 99 ? "over 7 px" : std::to_string(worst_unrectified).c_str());
  EXPECT_LT(worst, 0.25) << "px";
  EXPECT_GT(worst_unrectified, 3.0) << "the distortion must matter for the test to mean anything";

  BagExtractOptions refuse = options("refused", {(kRoot / "distorted.bag").string()});
  refuse.rectify = false;
  EXPECT_NE(extract_error(refuse).find("distorted"), std::string::npos) << extract_error(refuse);
  expect_nothing_written(refuse.out);
}

// Bad inputs: a named error (what, topic, stamp) and no output folder, no partial folder.
TEST_F(BagExtract, BadInputsAreNamedErrorsAndLeaveNothingBehind) {
  auto expect_error = [&](const std::string& name, const std::vector<Frame>& frames,
                          const std::vector<std::string>& needles) {
    write_bag(kRoot / (name + ".bag"), frames);
    const BagExtractOptions o = options(name, {(kRoot / (name + ".bag")).string()});
    const std::string e = extract_error(o);
    for (const auto& n : needles) EXPECT_NE(e.find(n), std::string::npos) << name << ": " << e;
    expect_nothing_written(o.out);
  };
  {
    auto f = stream(6);
    for (auto& x : f) x.info = false;
    expect_error("noinfo", f, {"no camera_info", "/camera/camera_info"});
  }
  {
    auto f = stream(6);
    f[4].width = 80;
    expect_error("resize", f, {"size changed", "64x48", "80x48", "/camera/image_raw",
                               "1700000000.400000000"});
  }
  {
    auto f = stream(6);
    f[5].tf = false;
    f[5].t = 0.9;  // after the last transform: tf2 cannot extrapolate
    expect_error("notf", f, {"no transform odom -> 'cam'", "1700000000.900000000"});
    BagExtractOptions skip = options("notf_skipped", {(kRoot / "notf.bag").string()});
    skip.skip_missing_tf = true;
    skip.val_fraction = 0;
    const BagExtractSummary s = extract_bags(skip);
    EXPECT_EQ(s.no_tf, 1u);
    EXPECT_EQ(s.frames_written, 5u);
  }
  {
    auto f = stream(6);
    f[2].encoding = "bayer_rggb8";
    expect_error("bayer", f, {"unsupported encoding 'bayer_rggb8'", "/camera/image_raw",
                              "1700000000.200000000"});
  }
  {  // a truncated recording (a robot switched off mid-write)
    write_bag(kRoot / "whole.bag", stream(20));
    const std::string bytes = rcvc_test::read_bytes(kRoot / "whole.bag");
    std::ofstream(kRoot / "truncated.bag", std::ios::binary)
        << bytes.substr(0, bytes.size() * 6 / 10);
    const BagExtractOptions o = options("truncated", {(kRoot / "truncated.bag").string()});
    const std::string e = extract_error(o);
    EXPECT_NE(e.find("truncated.bag: cannot read the bag"), std::string::npos) << e;
    expect_nothing_written(o.out);
  }
  {  // compressed images need decompressing first
    rosbag::Bag bag((kRoot / "compressed.bag").string(), rosbag::bagmode::Write);
    sensor_msgs::CompressedImage c;
    c.header.stamp = stamp_at(0);
    c.format = "jpeg";
    bag.write("/camera/image_raw", c.header.stamp, c);
    bag.close();
    const BagExtractOptions o = options("compressed", {(kRoot / "compressed.bag").string()});
    EXPECT_NE(extract_error(o).find("sensor_msgs/CompressedImage, not sensor_msgs/Image"),
              std::string::npos)
        << extract_error(o);
  }
  {  // an unknown distortion model with D != 0 cannot be rectified
    rosbag::Bag bag((kRoot / "fisheye.bag").string(), rosbag::bagmode::Write);
    for (int i = 0; i < 3; ++i) {
      const ros::Time stamp = stamp_at(0.1 * i);
      const sensor_msgs::Image m = mono8_msg(stamp, "", cv::Mat(8, 8, CV_8UC1, cv::Scalar(9)));
      sensor_msgs::CameraInfo info = camera_info(stamp, 8, 8, 5, 5, 4, 4);
      info.distortion_model = "mei";
      info.D = {0.1, 0.0, 0.0, 0.0, 0.0};
      bag.write("/camera/image_raw", stamp, m);
      bag.write("/camera/camera_info", stamp, info);
    }
    bag.close();
    const BagExtractOptions o = options("mei", {(kRoot / "fisheye.bag").string()});
    EXPECT_NE(extract_error(o).find("model 'mei'"), std::string::npos) << extract_error(o);
    expect_nothing_written(o.out);
  }
  {  // an existing folder is never written over
    fs::create_directories(kRoot / "existing");
    std::ofstream(kRoot / "existing/mine.txt") << "a user's file";
    write_bag(kRoot / "ok.bag", stream(6));
    const BagExtractOptions o = options("existing", {(kRoot / "ok.bag").string()});
    EXPECT_NE(extract_error(o).find("exists"), std::string::npos);
    EXPECT_EQ(rcvc_test::read_bytes(kRoot / "existing/mine.txt"), "a user's file");
  }
  {  // an interrupt (SIGINT in the tool) stops and cleans up
    std::atomic<bool> stop{true};
    BagExtractOptions o = options("interrupted", {(kRoot / "ok.bag").string()});
    o.stop = &stop;
    EXPECT_NE(extract_error(o).find("interrupted"), std::string::npos);
    expect_nothing_written(o.out);
  }
}

// (--help, an unknown option, a bad value: test_core_cli, for every tool.)
TEST_F(BagExtract, TheToolNamesAMissingBagAndExitsOne) {
  std::string out;
  EXPECT_EQ(run(std::string(RCVC_BAG_EXTRACT_BIN) + " --out " + (kRoot / "cli").string() + " " +
                    (kRoot / "missing.bag").string(),
                &out),
            1);
  EXPECT_NE(out.find("missing.bag: no such bag"), std::string::npos) << out;
}

// The six real KITTI odometry frames as a robot's bag: mono8 1241x376, camera_info from
// P0, their ground-truth poses as /tf. Extracted, then fine-tuned from the shipped model
// with those poses (--pose-source dataset): the photometric loss goes down.
TEST_F(BagExtract, RealKittiFramesExtractAndFineTuneWithTheLossGoingDown) {
  const fs::path src = fs::path(RCVC_SOURCE_DIR) / "../shared/data/real/kitti_odometry_00";
  ASSERT_TRUE(fs::exists(src / "poses.txt")) << src;
  const auto poses = read_rows(src / "poses.txt");
  const auto times = read_rows(src / "times.txt");
  ASSERT_EQ(poses.size(), 6u);
  const std::vector<double> P0 = [&] {
    std::ifstream in(src / "calib.txt");
    std::string key;
    std::vector<double> v(12);
    in >> key;
    for (double& x : v) in >> x;
    return v;
  }();
  std::vector<cv::Mat> grays;
  {
    rosbag::Bag bag((kRoot / "kitti.bag").string(), rosbag::bagmode::Write);
    tf2_msgs::TFMessage statics;  // base_link -> camera: identity, as /tf_static
    statics.transforms.push_back(transform_msg(Eigen::Isometry3d::Identity(), stamp_at(0),
                                           "base_link", "camera_gray_left"));
    bag.write("/tf_static", stamp_at(0), statics);
    for (size_t i = 0; i < 6; ++i) {
      char name[16];
      std::snprintf(name, sizeof(name), "%06zu.png", i);
      const cv::Mat g = cv::imread((src / "image_0" / name).string(), cv::IMREAD_GRAYSCALE);
      ASSERT_FALSE(g.empty());
      grays.push_back(g);
      const ros::Time stamp = stamp_at(times[i][0]);
      Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 4; ++c) T.matrix()(r, c) = poses[i][r * 4 + c];
      tf2_msgs::TFMessage tf;
      tf.transforms.push_back(transform_msg(T, stamp, "odom", "base_link"));
      bag.write("/tf", stamp, tf);
      const sensor_msgs::Image m = mono8_msg(stamp, "camera_gray_left", g);
      bag.write("/kitti/camera_gray_left/image_raw", stamp, m);
      sensor_msgs::CameraInfo info = camera_info(stamp, g.cols, g.rows, P0[0], P0[5], P0[2], P0[6]);
      bag.write("/kitti/camera_gray_left/camera_info", stamp, info);
    }
  }
  std::string log;
  const fs::path data = kRoot / "kitti_data";
  ASSERT_EQ(run(std::string(RCVC_BAG_EXTRACT_BIN) + " --out " + data.string() +
                    " --image-topic /kitti/camera_gray_left/image_raw --val-fraction 0 " +
                    (kRoot / "kitti.bag").string(),
                &log),
            0)
      << log;
  EXPECT_NE(log.find("6 frames written in 1 drive"), std::string::npos) << log;
  EXPECT_NE(log.find("fx 718.856"), std::string::npos) << log;
  fs::path drive;
  for (const auto& d : fs::directory_iterator(data))
    if (d.path().filename() != "splits") drive = d.path() / (d.path().filename().string() + "_drive_0001_sync");
  const auto got = read_rows(drive / "poses.txt");
  ASSERT_EQ(got.size(), 6u);
  double worst = 0;
  for (size_t i = 0; i < 6; ++i)
    for (size_t k = 0; k < 12; ++k) worst = std::max(worst, std::abs(got[i][k] - poses[i][k]));
  EXPECT_LE(worst, 1e-6);
  for (size_t i = 0; i < 6; ++i) {  // gray written as three equal channels, bytes unchanged
    char name[32];
    std::snprintf(name, sizeof(name), "%010zu.png", i);
    const cv::Mat bgr = cv::imread((drive / "image_02/data" / name).string(), cv::IMREAD_UNCHANGED);
    ASSERT_EQ(bgr.type(), CV_8UC3);
    std::vector<cv::Mat> ch;
    cv::split(bgr, ch);
    for (const auto& c : ch) EXPECT_EQ(cv::norm(c, grays[i], cv::NORM_INF), 0.0);
  }

  const fs::path out = kRoot / "kitti_finetune";
  ASSERT_EQ(run(std::string(RCVC_TRAIN_BIN) + " --data " + data.string() +
                    " --split splits/bag/train_files.txt --init " + RCVC_SOURCE_DIR +
                    "/models/default_metric.rcvc --pose-source dataset --batch-size 2 --workers 1"
                    " --max-steps 24 --log-every 1 --learning-rate 1e-4 --threads 2 --out " +
                    out.string() + " --export " + (out / "mine.rcvc").string() + " --export-all",
                &log),
            0)
      << log;
  // log.csv: step,epoch,lr,total,photometric,...
  std::ifstream in(out / "log.csv");
  std::string line;
  std::getline(in, line);
  std::vector<double> ph;
  while (std::getline(in, line)) {
    std::istringstream is(line);
    std::string cell;
    for (int c = 0; c <= 4 && std::getline(is, cell, ','); ++c)
      if (c == 4) ph.push_back(std::stod(cell));
  }
  ASSERT_EQ(ph.size(), 24u);
  double first = 0, last = 0;
  for (int i = 0; i < 6; ++i) {
    first += ph[i] / 6;
    last += ph[ph.size() - 1 - i] / 6;
  }
  std::printf("photometric loss: first 6 steps %.4f, last 6 steps %.4f\n", first, last);
  EXPECT_LT(last, first * 0.97);
  // The exported model (what the nodelet loads) keeps the shipped one's input size and
  // says it is metric.
  ASSERT_EQ(run(std::string(RCVC_INFO_BIN) + " --model " + (out / "mine.rcvc").string(), &log), 0)
      << log;
  EXPECT_NE(log.find("ResNet-18, input 320x96, depth 0.1..100, metric (scale 1)"), std::string::npos)
      << log;
}

// rcvc_drive_bag: a real KITTI odometry drive (the first 6 frames of kitti_odometry_clip1,
// its calib.txt and poses) written as a bag, extracted again by rcvc_bag_extract's code: the
// same images (gray replicated), the same intrinsics, and the same motion (each frame's pose
// relative to the first's, from the bag's /tf chain odom -> base_link -> camera).
TEST_F(BagExtract, ARecordedDriveAsABagExtractsToItsImagesIntrinsicsAndPoses) {
  const fs::path src = fs::path(RCVC_SOURCE_DIR) / "../shared/data/real/kitti_odometry_clip1";
  RCVC_REQUIRE_DATA((src / "poses.txt").string());
  const fs::path dir = rcvc_test::fresh_dir("rcvc_drive_bag");
  const fs::path seq = dir / "clip";
  rcvc_test::copy_odometry_frames(src, seq, 6);
  std::string log;
  ASSERT_EQ(run(std::string(RCVC_DRIVE_BAG_BIN) + " --drive " + seq.string() + " --out " +
                    (dir / "clip.bag").string(),
                &log),
            0)
      << log;
  BagExtractOptions o;
  o.bags = {(dir / "clip.bag").string()};
  o.out = (dir / "extracted").string();
  o.date = "2026_01_01";
  o.val_fraction = 0;
  const BagExtractSummary s = extract_bags(o);
  EXPECT_EQ(s.frames_written, 6u);
  EXPECT_TRUE(s.poses);
  const auto original = rcvc_depth::core::kitti::read_drive(seq.string());
  EXPECT_NEAR(s.camera.fx, original.K.fx, 1e-6);
  EXPECT_NEAR(s.camera.cx, original.K.cx, 1e-6);
  EXPECT_NEAR(s.camera.cy, original.K.cy, 1e-6);
  const auto back = rcvc_depth::core::kitti::read_drive(
      (dir / "extracted" / rcvc_depth::core::kitti::kitti_drive_folder(o.date, 1)).string());
  ASSERT_EQ(back.images.size(), 6u);
  using rcvc_depth::core::isometry;
  double worst_pixel = 0, worst_pose = 0;
  for (size_t i = 0; i < 6; ++i) {
    const cv::Mat a = cv::imread(original.images[i], cv::IMREAD_COLOR);
    const cv::Mat b = cv::imread(back.images[i], cv::IMREAD_COLOR);
    ASSERT_EQ(a.size(), b.size());
    worst_pixel = std::max(worst_pixel, cv::norm(a, b, cv::NORM_INF));
    const Eigen::Matrix4d d =
        ((isometry(original.poses[0]).inverse() * isometry(original.poses[i])).matrix() -
         (isometry(back.poses[0]).inverse() * isometry(back.poses[i])).matrix());
    worst_pose = std::max(worst_pose, d.cwiseAbs().maxCoeff());
  }
  EXPECT_EQ(worst_pixel, 0.0);
  EXPECT_LT(worst_pose, 1e-5);  // metres / rotation entries (the bag's floats, the file's text)
}
