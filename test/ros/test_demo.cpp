// `make demo` (scripts/demo.sh) as the README describes it: the shipped metric model on a
// rendered drive's rosbag through the depth nodelet, writing a KITTI-format depth PNG per
// frame, one PCD and summary.txt. The files it writes are read back here and checked
// against the summary and the rendered ground truth, computed independently of
// depth_recorder: the PNG count is the summary's "frames out", the abs_rel / delta < 1.25
// recomputed from the PNGs and the ground-truth PNGs equal the summary's (to the PNGs'
// 1/256 m quantisation), the PCD's organized points lie at the depths of that frame's PNG,
// and the metric figures stay within the README's bounds.
#include <gtest/gtest.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <string>

#include "support/test_support.h"

namespace fs = std::filesystem;

namespace {

double number_after(const std::string& text, const std::string& pattern) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(pattern))) return std::nan("");
  return std::stod(m[1]);
}

cv::Mat read_kitti_png(const fs::path& p) {  // uint16, metres x 256, 0 = no value
  const cv::Mat png = cv::imread(p.string(), cv::IMREAD_UNCHANGED);
  if (png.empty() || png.type() != CV_16UC1) return cv::Mat();
  cv::Mat d;
  png.convertTo(d, CV_32F, 1.0 / 256.0);
  return d;
}

}  // namespace

TEST(Demo, WritesDepthPngsACloudAndASummaryThatAgree) {
  const fs::path dir = rcvc_test::fresh_dir("demo");
  const fs::path log = dir / "demo.log";
  const std::string cmd = "RCVC_DEMO_DIR='" + dir.string() + "' RCVC_DEMO_PORT=" +
                          std::to_string(rcvc_test::free_port()) +
                          " RCVC_DEMO_RATE=1 bash '" + std::string(RCVC_SOURCE_DIR) +
                          "/scripts/demo.sh'";
  ASSERT_EQ(rcvc_test::run(cmd, log), 0) << rcvc_test::read_bytes(log);
  const std::string out = rcvc_test::read_bytes(log);
  const std::string summary = rcvc_test::read_bytes(dir / "depth_out" / "summary.txt");
  ASSERT_FALSE(summary.empty()) << out;
  EXPECT_NE(out.find(summary), std::string::npos) << "the summary is not what demo printed";
  EXPECT_NE(summary.find("model: " + std::string(RCVC_SOURCE_DIR) +
                         "/models/default_metric.rcvc (the shipped metric default, scale_mode none)"),
            std::string::npos)
      << summary;

  const double frames_in = number_after(summary, R"(frames in \(camera images seen\):\s+(\d+))");
  const double frames_out = number_after(summary, R"(frames out \(depth images\):\s+(\d+))");
  const double abs_rel = number_after(summary, R"(depth vs ground truth \(\d+ frames, \d+ pixels\): abs_rel ([0-9.]+))");
  const double delta1 = number_after(summary, R"(delta<1\.25 ([0-9.]+))");
  const double cloud_err = number_after(summary, R"(median \|p - p_gt\| / \|p_gt\| = ([0-9.]+))");
  const double latency = number_after(summary, R"(latency .*median ([0-9.]+) ms)");
  const double cloud_frame = number_after(summary, R"(cloud of frame (\d+))");
  EXPECT_EQ(frames_in, 50) << summary;  // the rendered drive's 50 frames
  EXPECT_GE(frames_out, 40) << summary;
  EXPECT_TRUE(std::isfinite(latency) && latency > 0) << summary;

  // Depth PNGs: one per frame out, recomputed against the ground truth.
  const fs::path gt_dir = dir / "2026_01_01/2026_01_01_drive_0001_sync/proj_depth/groundtruth/image_02";
  int pngs = 0, scored = 0;
  double sum_abs_rel = 0, sum_delta1 = 0;
  for (const auto& e : fs::directory_iterator(dir / "depth_out" / "depth")) {
    if (e.path().extension() != ".png") continue;
    ++pngs;
    const cv::Mat pred = read_kitti_png(e.path());
    const cv::Mat gt = read_kitti_png(gt_dir / e.path().filename());
    ASSERT_FALSE(pred.empty()) << e.path();
    ASSERT_FALSE(gt.empty()) << gt_dir / e.path().filename();
    ASSERT_EQ(pred.size(), gt.size()) << e.path();  // output_size input: the camera's size
    double a = 0, d = 0;
    long n = 0;
    for (int v = 0; v < gt.rows; ++v)
      for (int u = 0; u < gt.cols; ++u) {
        const double g = gt.at<float>(v, u), p = pred.at<float>(v, u);
        if (!(g > 1e-3 && g < 80.0 && p > 0)) continue;
        a += std::abs(p - g) / g;
        d += std::max(p / g, g / p) < 1.25 ? 1 : 0;
        ++n;
      }
    ASSERT_GT(n, 0) << e.path();
    sum_abs_rel += a / n;
    sum_delta1 += d / n;
    ++scored;
  }
  EXPECT_EQ(pngs, frames_out) << "one depth PNG per frame out";
  const double png_abs_rel = sum_abs_rel / scored, png_delta1 = sum_delta1 / scored;
  std::printf("demo: %d PNGs, abs_rel %.4f from the PNGs (summary %.3f), delta<1.25 %.4f (%.3f), "
              "cloud error %.3f, median latency %.1f ms\n",
              pngs, png_abs_rel, abs_rel, png_delta1, delta1, cloud_err, latency);
  EXPECT_NEAR(png_abs_rel, abs_rel, 2e-3);  // the summary prints 3 decimals; PNGs: 1/256 m
  EXPECT_NEAR(png_delta1, delta1, 2e-3);
  EXPECT_LT(abs_rel, 0.16);  // README: abs_rel 0.128 in metres, delta 0.845
  EXPECT_GT(delta1, 0.78);
  EXPECT_LT(cloud_err, 0.07);  // README: the cloud's median relative point error 6.4 %

  // The PCD: the organized cloud of frame `cloud_frame`, its points at that PNG's depths.
  char name[40];
  std::snprintf(name, sizeof name, "cloud_%010d.pcd", int(cloud_frame));
  pcl::PointCloud<pcl::PointXYZRGB> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(( dir / "depth_out" / name).string(), cloud), 0) << name;
  std::snprintf(name, sizeof name, "%010d.png", int(cloud_frame));
  const cv::Mat png = read_kitti_png(dir / "depth_out" / "depth" / name);
  ASSERT_FALSE(png.empty()) << name;
  ASSERT_GT(cloud.height, 1u) << "an organized cloud";
  ASSERT_EQ(png.cols % int(cloud.width), 0);
  const int step = png.cols / int(cloud.width);
  long finite = 0;
  double worst = 0;
  for (int r = 0; r < int(cloud.height); ++r)
    for (int c = 0; c < int(cloud.width); ++c) {
      const auto& p = cloud.at(c, r);
      if (!std::isfinite(p.z)) continue;
      ++finite;
      worst = std::max(worst, double(std::abs(p.z - png.at<float>(r * step, c * step))));
    }
  std::printf("demo: PCD %ux%u, %ld finite points, worst |z - PNG depth| %.5f m\n", cloud.width,
              cloud.height, finite, worst);
  EXPECT_GT(finite, long(cloud.width) * cloud.height / 2);
  EXPECT_LE(worst, 0.5 / 256 + 1e-4);  // the PNG rounds to 1/256 m
  fs::remove_all(dir);
}
