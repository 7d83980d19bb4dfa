// Core depth-image helpers (no ROS): intrinsics after crop + resize, back-projection,
// range masking, the colour view, and the camera-height scale on synthetic ground truth
// and on real KITTI LiDAR depth.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/camera_height_scale.h"
#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "support/test_support.h"

namespace core = rcvc_depth::core;
namespace synth = rcvc_depth::core::synth;

namespace {

const core::PinholeIntrinsics kK{640, 192, 371.2, 368.64, 319.5, 95.5};

}  // namespace

TEST(CropAndResize, MatchesWhereCvResizeSamplesTheInput) {
  // A ramp image whose value is its input column: after crop + cv::resize, the value at
  // an output pixel is the input column it came from, which the intrinsics must predict.
  cv::Mat ramp(192, 640, CV_32FC1);
  for (int v = 0; v < ramp.rows; ++v)
    for (int u = 0; u < ramp.cols; ++u) ramp.at<float>(v, u) = static_cast<float>(u);
  const cv::Rect crop(16, 8, 600, 160);
  cv::Mat out;
  cv::resize(ramp(crop), out, cv::Size(320, 96), 0, 0, cv::INTER_LINEAR);
  const core::PinholeIntrinsics k = core::crop_and_resize(kK, crop, 320, 96);
  EXPECT_EQ(k.width, 320);
  EXPECT_EQ(k.height, 96);
  EXPECT_NEAR(k.fx, kK.fx * 320.0 / 600.0, 1e-12);
  EXPECT_NEAR(k.fy, kK.fy * 96.0 / 160.0, 1e-12);
  for (int u : {5, 100, 200, 310}) {
    const double ray = (u - k.cx) / k.fx;  // the same ray through the input camera
    EXPECT_NEAR(out.at<float>(40, u), ray * kK.fx + kK.cx, 1e-3) << "column " << u;
  }
  const core::PinholeIntrinsics same = core::crop_and_resize(kK, cv::Rect(), 640, 192);
  EXPECT_DOUBLE_EQ(same.cx, kK.cx);
  EXPECT_DOUBLE_EQ(same.fy, kK.fy);
}

TEST(Backproject, PointReprojectsOntoItsPixel) {
  cv::Mat depth(96, 320, CV_32FC1);
  cv::randu(depth, 1.0, 60.0);
  const core::PinholeIntrinsics k = core::crop_and_resize(kK, cv::Rect(), 320, 96);
  for (int d : {1, 3}) {
    const cv::Mat xyz = core::backproject(depth, k, d);
    ASSERT_EQ(xyz.rows, core::decimated_size(96, d));
    ASSERT_EQ(xyz.cols, core::decimated_size(320, d));
    double worst = 0;
    for (int i = 0; i < xyz.rows; ++i)
      for (int j = 0; j < xyz.cols; ++j) {
        const cv::Vec3f p = xyz.at<cv::Vec3f>(i, j);
        ASSERT_FLOAT_EQ(p[2], depth.at<float>(i * d, j * d));
        const double u = k.fx * p[0] / p[2] + k.cx, v = k.fy * p[1] / p[2] + k.cy;
        worst = std::max({worst, std::abs(u - j * d), std::abs(v - i * d)});
      }
    EXPECT_LE(worst, 0.01) << "decimation " << d;
  }
}

TEST(Backproject, OutOfRangeBecomesNanNeverClamped) {
  cv::Mat depth(4, 6, CV_32FC1, cv::Scalar(10.0f));
  depth.at<float>(0, 0) = 0.05f;                                    // below min
  depth.at<float>(1, 1) = 120.0f;                                   // above max
  depth.at<float>(2, 2) = std::numeric_limits<float>::quiet_NaN();  // no depth
  depth.at<float>(3, 3) = 0.0f;                                     // no depth
  const cv::Mat xyz = core::backproject(depth, {6, 4, 5, 5, 2.5, 1.5}, 1, 0.1, 80.0);
  int nan = 0;
  for (int v = 0; v < 4; ++v)
    for (int u = 0; u < 6; ++u) {
      const float z = xyz.at<cv::Vec3f>(v, u)[2];
      if (std::isnan(z))
        ++nan;
      else
        EXPECT_FLOAT_EQ(z, 10.0f);
    }
  EXPECT_EQ(nan, 4);
  cv::Mat masked = depth.clone();
  core::invalidate_out_of_range(masked, 0.1, 80.0);
  EXPECT_TRUE(std::isnan(masked.at<float>(1, 1)));
  EXPECT_FLOAT_EQ(masked.at<float>(1, 2), 10.0f);
}

TEST(ColorizeInverseDepth, InvalidIsBlackNearAndFarDiffer) {
  cv::Mat depth(2, 3, CV_32FC1, cv::Scalar(5.0f));
  depth.at<float>(0, 0) = 1.0f;
  depth.at<float>(0, 1) = 50.0f;
  depth.at<float>(1, 2) = std::numeric_limits<float>::quiet_NaN();
  for (bool automatic : {false, true}) {
    const cv::Mat bgr = core::colorize_inverse_depth(depth, 1.0, 50.0, automatic);
    ASSERT_EQ(bgr.type(), CV_8UC3);
    EXPECT_EQ(bgr.at<cv::Vec3b>(1, 2), cv::Vec3b(0, 0, 0));
    EXPECT_NE(bgr.at<cv::Vec3b>(0, 0), bgr.at<cv::Vec3b>(0, 1));
  }
}

// ---------------------------------------------------------------------------
// Camera-height scale: the estimator on exact depth, so the test checks the estimator.

TEST(CameraHeightScale, RecoversTheScaleOfSyntheticGroundTruth) {
  synth::SequenceConfig cfg;
  cfg.frames = 12;
  cfg.seed = 3;
  const synth::Sequence seq(cfg);
  synth::Renderer renderer(seq.camera());
  synth::RenderedFrame frame;
  const core::PinholeIntrinsics& k = seq.camera();
  const double true_scale = 3.7;  // the "network" sees depth / 3.7
  core::CameraHeightScale est;    // 1.65 m, as the synthetic camera
  int valid = 0;
  double worst = 0;
  for (int i = 0; i < seq.size(); ++i) {
    seq.render(i, &renderer, &frame);
    cv::Mat rel = frame.depth / true_scale;
    const core::GroundFit fit = est.update(rel, k);
    if (!fit.valid) continue;
    ++valid;
    worst = std::max(worst, std::abs(est.last_raw_scale() / true_scale - 1.0));
  }
  std::printf(
      "synthetic: %d/%d valid fits, worst single-frame error %.4f %%, smoothed scale "
      "%.5f (true %.4f, error %.4f %%)\n",
      valid, seq.size(), 100 * worst, est.scale(), true_scale,
      100 * std::abs(est.scale() / true_scale - 1.0));
  EXPECT_GE(valid, seq.size() - 2);
  EXPECT_LT(worst, 2e-4);  // the README: within 0.02 %
  EXPECT_NEAR(est.scale() / true_scale, 1.0, 2e-4);
}

namespace {

std::map<std::string, std::vector<double>> read_kitti_calib(const std::string& path) {
  std::map<std::string, std::vector<double>> calib;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string key;
    s >> key;
    if (key.empty()) continue;
    key.pop_back();  // "P2:" -> "P2"
    double x;
    while (s >> x) calib[key].push_back(x);
  }
  return calib;
}

// Sparse depth for image_2: Velodyne points through P2 * R0_rect * Tr_velo_to_cam.
cv::Mat kitti_lidar_depth(const std::string& root, const std::string& id,
                          core::PinholeIntrinsics* K) {
  auto c = read_kitti_calib(root + "/calib/" + id + ".txt");
  Eigen::Matrix<double, 3, 4> P2 =
      Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>>(c.at("P2").data());
  Eigen::Matrix4d R0 = Eigen::Matrix4d::Identity();
  R0.topLeftCorner<3, 3>() =
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(c.at("R0_rect").data());
  Eigen::Matrix4d Tr = Eigen::Matrix4d::Identity();
  Tr.topRows<3>() =
      Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>>(c.at("Tr_velo_to_cam").data());
  const Eigen::Matrix<double, 3, 4> M = P2 * R0 * Tr;
  const cv::Mat image = cv::imread(root + "/image_2/" + id + ".png", cv::IMREAD_COLOR);
  std::vector<float> raw;
  {
    std::ifstream b(root + "/velodyne/" + id + ".bin", std::ios::binary | std::ios::ate);
    raw.resize(b.tellg() / sizeof(float));
    b.seekg(0);
    b.read(reinterpret_cast<char*>(raw.data()), raw.size() * sizeof(float));
  }
  cv::Mat depth(image.rows, image.cols, CV_32FC1, cv::Scalar(0.0f));
  for (size_t i = 0; i + 3 < raw.size(); i += 4) {
    const Eigen::Vector3d p = M * Eigen::Vector4d(raw[i], raw[i + 1], raw[i + 2], 1.0);
    if (p.z() <= 0.5) continue;  // behind or at the camera
    const int u = static_cast<int>(std::lround(p.x() / p.z()));
    const int v = static_cast<int>(std::lround(p.y() / p.z()));
    if (u < 0 || v < 0 || u >= depth.cols || v >= depth.rows) continue;
    float& d = depth.at<float>(v, u);
    if (d == 0.0f || p.z() < d) d = static_cast<float>(p.z());  // nearest wins
  }
  *K = {image.cols, image.rows, P2(0, 0), P2(1, 1), P2(0, 2), P2(1, 2)};
  return depth;
}

}  // namespace

// KITTI's colour camera is 1.65 m above the road. Frame 000002 climbs a street whose
// slope changes ahead of the car (one plane fits it worst). Held to the README's figures.
TEST(CameraHeightScale, RecoversKittiCameraHeightFromLidarDepth) {
  const std::string root = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_object";
  RCVC_REQUIRE_DATA(root + "/calib/000000.txt");  // skipped without; in CI a failure
  const double true_scale = 0.25;  // the "network" sees metres x 4
  core::CameraHeightScale est;
  // The README's figures, per frame and smoothed (measured 4.53 %, 1.25 %, 8.33 %; 1.25 %).
  const std::map<std::string, double> bound{{"000000", 0.046}, {"000001", 0.013}, {"000002", 0.084}};
  for (const std::string id : {"000000", "000001", "000002"}) {
    core::PinholeIntrinsics K;
    const cv::Mat depth = kitti_lidar_depth(root, id, &K);
    ASSERT_GT(cv::countNonZero(depth), 10000) << id;
    const core::GroundFit fit = est.update(depth * 4.0, K);
    ASSERT_TRUE(fit.valid) << id << ": " << fit.reason;
    const double scale = 1.65 / fit.height;
    std::printf(
        "KITTI %s: %d points, %d inliers, tilt %.2f deg, camera height %.3f m, scale "
        "%.4f (true %.4f, error %.2f %%)\n",
        id.c_str(), fit.points, fit.inliers, fit.tilt_deg, fit.height / 4.0, scale, true_scale,
        100 * std::abs(scale / true_scale - 1.0));
    EXPECT_NEAR(scale / true_scale, 1.0, bound.at(id)) << id;
  }
  std::printf("KITTI smoothed scale over the three frames: %.4f (error %.2f %%)\n", est.scale(),
              100 * std::abs(est.scale() / true_scale - 1.0));
  EXPECT_NEAR(est.scale() / true_scale, 1.0, 0.013);
}

// A network predicts a road from any image, a blank one too (the shipped relative model
// gave a valid-looking ground on uniform grey frames: test_camera_height_nodelet). With the
// image, a ground region without texture is no fit, whatever the depth says.
TEST(CameraHeightScale, AGroundRegionWithoutTextureIsNoFit) {
  const core::PinholeIntrinsics k{320, 96, 185.6, 184.32, 159.5, 47.5};
  cv::Mat road(96, 320, CV_32FC1, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  for (int v = 50; v < 96; ++v)
    for (int u = 0; u < 320; ++u) road.at<float>(v, u) = 1.65f * k.fy / (v - k.cy);
  // Spread by value: uniform 0; half the rows 0, half 255 -> 0.5 of full scale; 16-bit and
  // float scaled by their own full scale; rows above roi_top do not count.
  const cv::Mat grey(96, 320, CV_8UC3, cv::Scalar::all(128));
  EXPECT_EQ(core::ground_texture(grey, 0.55), 0.0);
  cv::Mat stripes(96, 320, CV_8UC1, cv::Scalar(0));
  for (int v = 0; v < 96; v += 2) stripes.row(v).setTo(255);
  EXPECT_NEAR(core::ground_texture(stripes, 0.5), 0.5, 1e-9);
  cv::Mat stripes16, stripesf;
  stripes.convertTo(stripes16, CV_16UC1, 257.0);
  stripes.convertTo(stripesf, CV_32FC1, 1.0 / 255.0);
  EXPECT_NEAR(core::ground_texture(stripes16, 0.5), 0.5, 1e-9);
  EXPECT_NEAR(core::ground_texture(stripesf, 0.5), 0.5, 1e-6);
  cv::Mat sky_texture = grey.clone();
  cv::randu(sky_texture.rowRange(0, 40), 0, 256);  // texture above the region only
  EXPECT_EQ(core::ground_texture(sky_texture, 0.55), 0.0);

  core::CameraHeightScale est;
  const core::GroundFit blank = est.update(road, k, grey);
  EXPECT_FALSE(blank.valid);
  EXPECT_NE(blank.reason.find("no texture"), std::string::npos) << blank.reason;
  EXPECT_EQ(est.rejected_fits(), 1);
  EXPECT_FALSE(est.has_scale());
  cv::Mat asphalt(96, 320, CV_8UC3);
  cv::randn(asphalt, cv::Scalar::all(100), cv::Scalar::all(12));  // ~0.047 of full scale
  EXPECT_TRUE(est.update(road, k, asphalt).valid);
  EXPECT_TRUE(est.update(road, k).valid);  // without an image: no check
  EXPECT_NEAR(est.scale(), 1.0, 1e-3);
  core::GroundPlaneConfig off;
  off.min_texture = 0.0;
  core::CameraHeightScale unchecked(off);
  EXPECT_TRUE(unchecked.update(road, k, grey).valid);
}

TEST(CameraHeightScale, RejectsAFrameWithoutGroundAndKeepsTheSmoothedScale) {
  core::CameraHeightScale est;
  const core::PinholeIntrinsics k{320, 96, 185.6, 184.32, 159.5, 47.5};
  // A flat road 1.65 / 2 units below the camera: scale 2.
  cv::Mat road(96, 320, CV_32FC1, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  for (int v = 50; v < 96; ++v)
    for (int u = 0; u < 320; ++u) road.at<float>(v, u) = 0.825f * k.fy / (v - k.cy);
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(est.update(road, k).valid);
  EXPECT_NEAR(est.scale(), 2.0, 1e-3);
  const cv::Mat wall(96, 320, CV_32FC1, cv::Scalar(8.0f));  // fronto-parallel: no ground
  const core::GroundFit fit = est.update(wall, k);
  EXPECT_FALSE(fit.valid);
  EXPECT_FALSE(fit.reason.empty());
  EXPECT_EQ(est.rejected_fits(), 1);
  EXPECT_NEAR(est.scale(), 2.0, 1e-3);
  // One wrong fit (a road at twice the height) does not move the median of the window.
  cv::Mat high = road * 2.0;
  est.update(high, k);
  EXPECT_NEAR(est.scale(), 2.0, 1e-3);
  // A new camera height (dynamic_reconfigure) applies to the whole window at once.
  est.set_camera_height(3.3);
  EXPECT_NEAR(est.scale(), 4.0, 2e-3);
  est.set_camera_height(1.65);
  EXPECT_NEAR(est.scale(), 2.0, 1e-3);
}
