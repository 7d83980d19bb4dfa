// rcvc_eval's metrics against hand-computed values, median scaling and the Garg crop;
// Velodyne ground truth on the real KITTI object frames.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <opencv2/imgcodecs.hpp>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/kitti/lidar.h"
#include "rcvc_depth/core/eval/metrics.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

TEST(Metrics, SevenMetricsMatchHandComputedValues) {
  const std::vector<double> gt = {10.0, 20.0, 5.0, 40.0};
  const std::vector<double> pred = {12.0, 18.0, 5.0, 60.0};
  const DepthMetrics m = compute_errors(gt, pred);
  // abs_rel = mean(|g-p|/g) = (0.2 + 0.1 + 0 + 0.5) / 4
  EXPECT_NEAR(m.abs_rel, 0.8 / 4, 1e-12);
  // sq_rel = mean((g-p)^2/g) = (0.4 + 0.2 + 0 + 10) / 4
  EXPECT_NEAR(m.sq_rel, 10.6 / 4, 1e-12);
  EXPECT_NEAR(m.rmse, std::sqrt((4.0 + 4.0 + 0.0 + 400.0) / 4), 1e-12);
  const double l = std::pow(std::log(10.0 / 12), 2) + std::pow(std::log(20.0 / 18), 2) +
                   std::pow(std::log(40.0 / 60), 2);
  EXPECT_NEAR(m.rmse_log, std::sqrt(l / 4), 1e-12);
  // thresholds: 1.2, 1.111, 1, 1.5 -> a1 = 3/4 (1.5 > 1.25), a2 = 4/4 (1.5 < 1.5625)
  EXPECT_NEAR(m.a1, 0.75, 1e-12);
  EXPECT_NEAR(m.a2, 1.0, 1e-12);
  EXPECT_NEAR(m.a3, 1.0, 1e-12);
}

TEST(Metrics, MedianScalingCapAndCropFollowMonodepth2) {
  // 4 x 4 ground truth; a prediction that is exactly half of it everywhere.
  cv::Mat gt(4, 4, CV_32FC1), pred(4, 4, CV_32FC1);
  for (int i = 0; i < 16; ++i) {
    gt.at<float>(i / 4, i % 4) = 2.0f + i;
    pred.at<float>(i / 4, i % 4) = (2.0f + i) / 2;
  }
  gt.at<float>(0, 0) = 0.0f;   // no value: ignored
  gt.at<float>(0, 1) = 90.0f;  // beyond 80 m: ignored
  pred.at<float>(0, 1) = 45.0f;  // half of it, as everywhere
  EvalOptions o;
  ImageEval r = evaluate_image(gt, pred, o);
  EXPECT_EQ(r.pixels, 14u);
  EXPECT_NEAR(r.ratio, 2.0, 1e-6);
  EXPECT_NEAR(r.metrics.abs_rel, 0.0, 1e-6);
  EXPECT_NEAR(r.metrics.a1, 1.0, 1e-12);
  // Monodepth2's other splits (rcvc_eval --protocol kitti-depth): every gt > 0 counts, the
  // 90 m pixel too; its prediction 45 x 2 = 90 is capped to 80: error 10 / 90 there.
  EvalOptions any_gt;
  any_gt.range_mask = false;
  const ImageEval all = evaluate_image(gt, pred, any_gt);
  EXPECT_EQ(all.pixels, 15u);
  EXPECT_NEAR(all.metrics.abs_rel, (10.0 / 90.0) / 15, 1e-6);
  // Without median scaling the factor 2 shows: abs_rel = 0.5 exactly.
  o.median_scaling = false;
  r = evaluate_image(gt, pred, o);
  EXPECT_NEAR(r.metrics.abs_rel, 0.5, 1e-6);
  // A fixed scale (stereo models: 5.4) is applied before; here 2 fixes it.
  o.scale = 2.0;
  EXPECT_NEAR(evaluate_image(gt, pred, o).metrics.abs_rel, 0.0, 1e-6);
  // Predictions are capped to [1e-3, 80]: 1000 m becomes 80 m.
  cv::Mat far(4, 4, CV_32FC1, cv::Scalar(1000.0f)), g50(4, 4, CV_32FC1, cv::Scalar(50.0f));
  EvalOptions raw;
  raw.median_scaling = false;
  EXPECT_NEAR(evaluate_image(g50, far, raw).metrics.abs_rel, 30.0 / 50.0, 1e-6);
  // Garg crop of a 375 x 1242 image keeps rows [153, 371) and columns [44, 1197).
  cv::Mat big(375, 1242, CV_32FC1, cv::Scalar(10.0f));
  EvalOptions crop;
  crop.garg_crop = true;
  EXPECT_EQ(evaluate_image(big, big, crop).pixels, size_t(371 - 153) * (1197 - 44));
}

TEST(Metrics, VelodyneScanProjectsOntoRealKittiImages) {
  const std::string root = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_object/";
  for (const char* id : {"000000", "000001", "000002"}) {
    const cv::Mat image = cv::imread(root + "image_2/" + id + ".png", cv::IMREAD_COLOR);
    ASSERT_FALSE(image.empty());
    const kitti::VelodyneCalib calib = kitti::read_kitti_object_calib(root + "calib/" + id + ".txt");
    const auto scan = kitti::read_velodyne(root + "velodyne/" + id + ".bin");
    ASSERT_GT(scan.size(), 50000u);
    const cv::Mat depth = kitti::velodyne_depth(scan, calib, image.cols, image.rows);
    const int n = cv::countNonZero(depth);
    // A HDL-64 scan covers the lower part of the image with some 15-25 k points.
    EXPECT_GT(n, 10000) << id;
    EXPECT_LT(n, 40000) << id;
    double lo, hi;
    cv::minMaxLoc(depth, &lo, &hi, nullptr, nullptr, depth > 0);
    EXPECT_GT(lo, 0.5);
    EXPECT_LT(hi, 125.0);
    // Camera z of a point is its forward distance: close to the LiDAR x (offset < 0.5 m).
  }
}

// The Velodyne ground truth against an independent reference: Monodepth2's
// generate_depth_map written in float64 numpy (test/python/velodyne_reference.py: LiDAR
// x >= 0, P2 R0 Tr, round - 1, nearest depth per pixel) on the three real object frames.
TEST(Metrics, VelodyneDepthEqualsMonodepth2sGenerateDepthMap) {
  const std::string root = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_object";
  RCVC_REQUIRE_DATA(root + "/velodyne/000000.bin");
  const fs::path dir = rcvc_test::fresh_dir("rcvc_velodyne_reference");
  const std::string cmd = std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                          "/test/python/velodyne_reference.py --root " + root + " --out " +
                          (dir / "reference.rcvc").string() + " 000000 000001 000002";
  ASSERT_EQ(rcvc_test::run(cmd, dir / "reference.log"), 0)
      << rcvc_test::read_bytes(dir / "reference.log");
  const Checkpoint ref = Checkpoint::load_tensors((dir / "reference.rcvc").string());
  for (const std::string id : {"000000", "000001", "000002"}) {
    const cv::Mat image = cv::imread(root + "/image_2/" + id + ".png", cv::IMREAD_COLOR);
    const cv::Mat ours =
        kitti::velodyne_depth(kitti::read_velodyne(root + "/velodyne/" + id + ".bin"),
                       kitti::read_kitti_object_calib(root + "/calib/" + id + ".txt"), image.cols, image.rows);
    const torch::Tensor* r = ref.find("depth_" + id);
    ASSERT_NE(r, nullptr) << id;
    ASSERT_EQ(r->size(0), ours.rows);
    ASSERT_EQ(r->size(1), ours.cols);
    const torch::Tensor theirs = r->contiguous();
    const float* t = theirs.data_ptr<float>();
    int both = 0, only_ours = 0, only_theirs = 0;
    double worst = 0;
    for (int v = 0; v < ours.rows; ++v)
      for (int u = 0; u < ours.cols; ++u) {
        const float a = ours.at<float>(v, u), b = t[size_t(v) * ours.cols + u];
        if (a > 0 && b > 0) {
          ++both;
          worst = std::max(worst, double(std::abs(a - b)) / b);
        } else if (a > 0) {
          ++only_ours;
        } else if (b > 0) {
          ++only_theirs;
        }
      }
    std::printf("%s: %d pixels with depth in both, %d only ours, %d only the reference, worst "
                "relative difference %.2e\n",
                id.c_str(), both, only_ours, only_theirs, worst);
    EXPECT_GT(both, 10000) << id;
    EXPECT_EQ(only_ours + only_theirs, 0) << id;
    EXPECT_LT(worst, 1e-6) << id;
  }
}

// The printed median-scaling ratio and its spread as Monodepth2 prints them, against numpy
// (np.median, np.std(r / med)) on the same numbers, even and odd counts.
TEST(Metrics, RatioSummaryMatchesNumpy) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(20.0, 200.0);
  for (int n : {14, 15, 2, 1}) {
    std::vector<double> r(n);
    std::string list;
    for (double& x : r) {
      x = u(rng);
      char b[32];
      std::snprintf(b, sizeof b, "%.17g,", x);
      list += b;
    }
    const RatioSummary s = summarize_ratios(r);
    const std::string cmd = std::string(RCVC_PYTHON) +
                            " -c 'import numpy as np; r = np.array([" + list +
                            "]); m = np.median(r); print(\"%.17g %.17g\" % (m, np.std(r / m)))'";
    FILE* p = popen(cmd.c_str(), "r");
    ASSERT_NE(p, nullptr);
    double med = -1, spread = -1;
    ASSERT_EQ(std::fscanf(p, "%lf %lf", &med, &spread), 2) << cmd;
    pclose(p);
    std::printf("%d ratios: median %.6f (numpy %.6f), spread %.6f (numpy %.6f)\n", n, s.median,
                med, s.spread, spread);
    EXPECT_NEAR(s.median, med, 1e-9 * med) << n;
    EXPECT_NEAR(s.spread, spread, 1e-9) << n;
  }
  EXPECT_EQ(summarize_ratios({}).median, 0.0);
}
