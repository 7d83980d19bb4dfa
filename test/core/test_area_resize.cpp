// core/area_resize (issue 15): the one-pass shrink of a camera frame into the network's float
// planes gives the values of the plain order of operations (the frame to float, times the
// pixel scale, cv::resize INTER_AREA, then the channels picked) up to float rounding, for
// integer and non-integer ratios, one axis unchanged, every pixel depth and channel count,
// and an ROI (a non-continuous image).
#include <gtest/gtest.h>

#include <array>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <vector>

#include "rcvc_depth/core/infer/area_resize.h"

using rcvc_depth::core::area_shrink_applies;
using rcvc_depth::core::area_shrink_planar;

namespace {

// The reference: float conversion of the whole image, INTER_AREA, then the planes.
std::vector<cv::Mat> reference(const cv::Mat& image, cv::Size size, double scale,
                               const std::array<int, 3>& planes) {
  cv::Mat f, r;
  image.convertTo(f, CV_MAKETYPE(CV_32F, image.channels()), scale);
  cv::resize(f, r, size, 0, 0, cv::INTER_AREA);
  std::vector<cv::Mat> ch;
  cv::split(r, ch);
  return {ch[planes[0]], ch[planes[1]], ch[planes[2]]};
}

double max_diff(const std::vector<float>& got, const std::vector<cv::Mat>& want, cv::Size size) {
  double d = 0;
  for (int p = 0; p < 3; ++p) {
    const cv::Mat g(size, CV_32F, const_cast<float*>(got.data()) + p * size.area());
    d = std::max(d, cv::norm(g, want[p], cv::NORM_INF));
  }
  return d;
}

}  // namespace

TEST(AreaShrink, EqualsFloatConversionThenInterAreaUpToRounding) {
  cv::RNG rng(3);
  const std::vector<std::pair<cv::Size, cv::Size>> cases = {
      {{1936, 1216}, {320, 96}},  // a large camera to the shipped size (6.05 x 12.67)
      {{1242, 375}, {640, 192}},  // KITTI to 640 x 192 (non-integer on both axes)
      {{640, 192}, {320, 96}},    // integer ratio 2 (cv::resize's fast area path)
      {{960, 288}, {320, 96}},    // integer ratio 3
      {{641, 193}, {320, 96}},    // just over 2
      {{320, 200}, {320, 96}},    // one axis unchanged
      {{101, 53}, {7, 3}},        // large odd ratios
      {{320, 96}, {320, 96}}};    // the same size: a copy
  double worst = 0;
  for (const auto& [in, out] : cases) {
    for (const int type : {CV_8UC1, CV_8UC3, CV_8UC4, CV_16UC3, CV_32FC3}) {
      cv::Mat image(in, type);
      const int depth = CV_MAT_DEPTH(type);
      if (depth == CV_32F)
        rng.fill(image, cv::RNG::UNIFORM, 0.0, 1.0);
      else
        rng.fill(image, cv::RNG::UNIFORM, 0, depth == CV_8U ? 256 : 65536);
      const double scale = depth == CV_8U ? 1.0 / 255 : depth == CV_16U ? 1.0 / 65535 : 1.0;
      const std::array<int, 3> planes = image.channels() == 1 ? std::array<int, 3>{0, 0, 0}
                                                              : std::array<int, 3>{2, 1, 0};
      ASSERT_TRUE(area_shrink_applies(image, out)) << in << " -> " << out;
      std::vector<float> got(3 * out.area(), -1.f);
      area_shrink_planar(image, out, scale, planes, got.data());
      const double d = max_diff(got, reference(image, out, scale, planes), out);
      worst = std::max(worst, d);
      // Values in [0, 1]: a few float32 ulps of 1 (1.2e-7) from the other summation order.
      // A weight wrong by one part in a thousand moves them by ~1e-4.
      EXPECT_LE(d, 6e-7) << in << " -> " << out << " type " << type;
    }
  }
  std::printf("largest difference to convert + INTER_AREA: %.3g\n", worst);
}

TEST(AreaShrink, ReadsAnRoiAndPicksTheChannels) {
  cv::Mat big(300, 500, CV_8UC3);
  cv::RNG(4).fill(big, cv::RNG::UNIFORM, 0, 256);
  const cv::Mat roi = big(cv::Rect(37, 21, 411, 250));  // not continuous
  ASSERT_FALSE(roi.isContinuous());
  const cv::Size out(100, 40);
  std::vector<float> rgb(3 * out.area()), bgr(3 * out.area());
  area_shrink_planar(roi, out, 1.0 / 255, {0, 1, 2}, rgb.data());
  area_shrink_planar(roi, out, 1.0 / 255, {2, 1, 0}, bgr.data());
  EXPECT_LE(max_diff(rgb, reference(roi.clone(), out, 1.0 / 255, {0, 1, 2}), out), 6e-7);
  // The planes swap, exactly.
  for (int i = 0; i < out.area(); ++i) {
    ASSERT_EQ(rgb[i], bgr[2 * out.area() + i]);
    ASSERT_EQ(rgb[out.area() + i], bgr[out.area() + i]);
  }
}

TEST(AreaShrink, NamesWhatDoesNotApply) {
  const cv::Mat image(96, 320, CV_8UC3, cv::Scalar::all(7));
  std::vector<float> out(3 * 640 * 192);
  EXPECT_FALSE(area_shrink_applies(image, {640, 192}));  // enlarging: not an area average
  EXPECT_FALSE(area_shrink_applies(image, {320, 97}));   // one axis enlarged
  EXPECT_FALSE(area_shrink_applies(cv::Mat(96, 320, CV_8SC3), {160, 48}));
  EXPECT_FALSE(area_shrink_applies(cv::Mat(96, 320, CV_8UC2), {160, 48}));
  EXPECT_FALSE(area_shrink_applies(cv::Mat(), {160, 48}));
  EXPECT_THROW(area_shrink_planar(image, {640, 192}, 1.0, {0, 1, 2}, out.data()),
               std::invalid_argument);
  EXPECT_THROW(area_shrink_planar(image, {160, 48}, 1.0, {0, 1, 3}, out.data()),
               std::invalid_argument);
  const cv::Mat grey(96, 320, CV_8UC1, cv::Scalar::all(7));
  EXPECT_THROW(area_shrink_planar(grey, {160, 48}, 1.0, {0, 1, 0}, out.data()),
               std::invalid_argument);
  // A uniform image stays uniform (weights sum to one).
  area_shrink_planar(image, {160, 48}, 1.0 / 255, {0, 1, 2}, out.data());
  for (int i = 0; i < 3 * 160 * 48; ++i) ASSERT_NEAR(out[i], 7.0 / 255, 1e-7);
}
