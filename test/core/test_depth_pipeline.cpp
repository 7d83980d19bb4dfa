// core::DepthPipeline, the depth nodelet's rules without ROS, checked with numbers computed
// here from the model itself (DepthModel::infer / preprocess on the same image) and the
// pinhole model: metric gating and its reasons, fixed scale, the camera_height state, NaN for
// non-finite depth, the decimated cloud grid, the cloud's colour source, crop and swapped
// weights.
#include <gtest/gtest.h>
#include <pcl/console/print.h>
#include <torch/torch.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <limits>
#include <memory>
#include <opencv2/core.hpp>
#include <stdexcept>
#include <vector>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/depth_pipeline.h"
#include "rcvc_depth/core/infer/tensor_image.h"

using namespace rcvc_depth::core;

namespace {

constexpr int kW = 640, kH = 192;  // camera; the model is 320 x 96

std::shared_ptr<DepthModel> random_model(bool metric, double depth_scale = 1.0,
                                         double min_depth = kMinDepth, double max_depth = kMaxDepth,
                                         double focal_reference = 0.0) {
  ModelCard card;
  card.focal_reference = focal_reference;
  card.width = 320;
  card.height = 96;
  card.metric = metric;
  card.depth_scale = depth_scale;
  card.min_depth = min_depth;
  card.max_depth = max_depth;
  torch::manual_seed(1);
  auto m = std::make_shared<DepthModel>(card);
  m->eval();
  m->fold_batch_norm();
  return m;
}

cv::Mat camera_image() {
  cv::Mat m(kH, kW, CV_8UC3);
  cv::RNG rng(7);
  rng.fill(m, cv::RNG::UNIFORM, 0, 256);  // texture, so depth varies over the image
  return m;
}

PinholeIntrinsics camera_K() {
  return {kW, kH, 0.58 * kW, 1.92 * kH, 0.5 * kW - 0.5, 0.5 * kH - 0.5};
}

cv::Mat model_depth(DepthModel& m, const cv::Mat& image, ColorOrder order,
                    bool input_size = false) {
  return tensor_to_mat(m.infer(image, order, input_size).depth);
}

// Largest |a - b| over CV_32FC1 images of one size; NaN against NaN counts 0, NaN against a
// number infinity.
double max_abs_diff(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != CV_32FC1 || b.type() != CV_32FC1)
    return std::numeric_limits<double>::infinity();
  double worst = 0;
  for (int v = 0; v < a.rows; ++v)
    for (int u = 0; u < a.cols; ++u) {
      const float x = a.at<float>(v, u), y = b.at<float>(v, u);
      if (std::isnan(x) && std::isnan(y)) continue;
      if (std::isnan(x) != std::isnan(y)) return std::numeric_limits<double>::infinity();
      worst = std::max(worst, std::abs(double(x) - double(y)));
    }
  return worst;
}

int count_nan(const cv::Mat& m) {
  int n = 0;
  for (int v = 0; v < m.rows; ++v)
    for (int u = 0; u < m.cols; ++u) n += std::isnan(m.at<float>(v, u));
  return n;
}

}  // namespace

TEST(DepthPipeline, MetricCardGivesTheModelsDepthAsMetres) {
  auto model = random_model(true);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  DepthSettings s;
  const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  EXPECT_TRUE(out.metric);
  EXPECT_EQ(out.withheld, "");
  EXPECT_EQ(out.scale, 1.0);
  ASSERT_EQ(out.depth.size(), cv::Size(320, 96));
  const cv::Mat expected = model_depth(*model, image, ColorOrder::kRGB);
  EXPECT_EQ(count_nan(expected), 0);
  EXPECT_EQ(max_abs_diff(out.depth, expected), 0.0);
  EXPECT_EQ(max_abs_diff(out.relative, expected), 0.0);
  // Half size: f halves, pixel centres map as (c + 0.5) / 2 - 0.5.
  EXPECT_DOUBLE_EQ(out.K.fx, 0.58 * kW / 2);
  EXPECT_DOUBLE_EQ(out.K.fy, 1.92 * kH / 2);
  EXPECT_DOUBLE_EQ(out.K.cx, 159.5);
  EXPECT_DOUBLE_EQ(out.K.cy, 47.5);
  EXPECT_EQ(out.K.width, 320);
  EXPECT_EQ(out.K.height, 96);
}

// A card with focal_reference (a network trained for one fx / width, rcvc_train
// --focal-reference): the depth of a camera with fx / width r is the network's times
// r / focal_reference; with a crop, the cropped image's fx / width (what the network saw).
TEST(DepthPipeline, FocalReferenceScalesTheDepthByTheCamerasFocalLength) {
  auto plain = random_model(true);
  // The same weights (the same seed), trained for half of this camera's fx / width 0.58.
  auto focal = random_model(true, 1.0, kMinDepth, kMaxDepth, 0.29);
  const cv::Mat image = camera_image();
  const cv::Mat expected = model_depth(*plain, image, ColorOrder::kRGB);
  DepthPipeline pipeline(focal, ScaleMode::kNone);
  DepthSettings s;
  const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  EXPECT_LT(max_abs_diff(out.depth, cv::Mat(expected * 2.0)), 1e-5 * 100);
  EXPECT_GT(max_abs_diff(out.depth, expected), 0.1);
  // The left half of the image: fx / width doubles, and with it the depth.
  s.crop = cv::Rect(0, 0, kW / 2, kH);
  const DepthFrame half = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  const cv::Mat expected_half = model_depth(*plain, image(s.crop), ColorOrder::kRGB);
  EXPECT_DOUBLE_EQ(half.K.fx / half.K.width, 1.16);
  EXPECT_LT(max_abs_diff(half.depth, cv::Mat(expected_half * 4.0)), 1e-5 * 100);
}

TEST(DepthPipeline, RelativeCardWithoutScaleIsWithheldWithTheNamedReason) {
  auto model = random_model(false);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  DepthSettings s;
  s.model_name = "models/default.rcvc";
  const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  EXPECT_FALSE(out.metric);
  EXPECT_EQ(out.withheld,
            "model 'models/default.rcvc' gives relative depth (its card says not metric) and "
            "scale_mode is none: depth/image and depth/points (metres) are not published; set "
            "scale_mode to camera_height or fixed, or publish_relative: true for "
            "depth_relative/image");
  // The relative depth is still there, in the model's units.
  EXPECT_EQ(max_abs_diff(out.relative, model_depth(*model, image, ColorOrder::kRGB)), 0.0);
  EXPECT_EQ(max_abs_diff(out.depth, out.relative), 0.0);

  EXPECT_TRUE(has_metric_scale(ScaleMode::kNone, true, false));
  EXPECT_FALSE(has_metric_scale(ScaleMode::kNone, false, true));
  EXPECT_TRUE(has_metric_scale(ScaleMode::kFixed, false, false));
  EXPECT_FALSE(has_metric_scale(ScaleMode::kCameraHeight, true, false));
  EXPECT_TRUE(has_metric_scale(ScaleMode::kCameraHeight, false, true));
}

TEST(DepthPipeline, CameraHeightWithoutAGroundFitIsWithheldNamingTheFitAndCountsFits) {
  auto model = random_model(false);
  pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);  // its RANSAC failures, as the nodelet
  DepthPipeline pipeline(model, ScaleMode::kCameraHeight);
  const cv::Mat image = camera_image();  // noise: no road plane in a random network's depth
  DepthSettings s;
  for (long n = 1; n <= 2; ++n) {
    const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
    EXPECT_FALSE(out.metric);
    EXPECT_FALSE(out.scale_valid);
    EXPECT_EQ(out.scale, 1.0);
    EXPECT_EQ(out.fits_valid, 0);
    EXPECT_EQ(out.fits_rejected, n);  // the state is the pipeline's, kept between frames
    EXPECT_FALSE(out.scale_note.empty());
    EXPECT_EQ(out.withheld,
              "camera_height: no valid ground fit yet, so no metric scale: depth/image and "
              "depth/points wait for one (last fit: " +
                  out.scale_note + ")");
  }
}

TEST(DepthPipeline, FixedScaleMultipliesDepthAndCloudZByTheFactor) {
  auto model = random_model(false);  // fixed: metres whatever the card says
  DepthPipeline pipeline(model, ScaleMode::kFixed);
  const cv::Mat image = camera_image();
  const cv::Mat relative = model_depth(*model, image, ColorOrder::kRGB);
  DepthSettings s;
  s.scale_factor = 2.0;
  DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  EXPECT_TRUE(out.metric);
  EXPECT_EQ(out.withheld, "");
  EXPECT_EQ(out.scale, 2.0);
  EXPECT_EQ(max_abs_diff(out.relative, relative), 0.0);
  EXPECT_EQ(max_abs_diff(out.depth, relative * 2.0), 0.0);
  DepthPipeline::cloud(out, s);
  ASSERT_EQ(out.points.size(), out.depth.size());
  std::vector<cv::Mat> xyz;
  cv::split(out.points, xyz);
  EXPECT_EQ(max_abs_diff(xyz[2], relative * 2.0), 0.0);

  s.scale_factor = 5.4;
  out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  double worst = 0;
  for (int v = 0; v < relative.rows; ++v)
    for (int u = 0; u < relative.cols; ++u) {
      const double want = 5.4 * relative.at<float>(v, u);
      worst = std::max(worst, std::abs(out.depth.at<float>(v, u) - want) / want);
    }
  EXPECT_LE(worst, 1e-6);  // float rounding of the product only
}

TEST(DepthPipeline, NonFiniteDepthBecomesNaN) {
  // A depth scale that makes the farther half of the pixels overflow float: +inf from the
  // model, NaN from the pipeline; the nearer half unchanged.
  auto probe = random_model(true, 1.0, 10.0, 1000.0);
  const cv::Mat image = camera_image();
  cv::Mat sorted = model_depth(*probe, image, ColorOrder::kRGB).reshape(1, 1).clone();
  cv::sort(sorted, sorted, cv::SORT_ASCENDING);
  const double median = sorted.at<float>(0, sorted.cols / 2);
  auto model = random_model(true, 0.999 * FLT_MAX / median, 10.0, 1000.0);
  const cv::Mat raw = model_depth(*model, image, ColorOrder::kRGB);
  int inf = 0, finite = 0;
  cv::Mat expected = raw.clone();
  for (int v = 0; v < raw.rows; ++v)
    for (int u = 0; u < raw.cols; ++u) {
      const float d = raw.at<float>(v, u);
      if (std::isinf(d)) ++inf;
      if (std::isfinite(d) && d > 0) ++finite;
      if (!std::isfinite(d) || d <= 0) expected.at<float>(v, u) = std::nanf("");
    }
  ASSERT_GT(inf, 1000);  // the test means something: both kinds are there
  ASSERT_GT(finite, 1000);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), DepthSettings());
  EXPECT_EQ(count_nan(out.relative), inf);
  EXPECT_EQ(count_nan(out.depth), inf);
  EXPECT_EQ(max_abs_diff(out.relative, expected), 0.0);
  EXPECT_EQ(max_abs_diff(out.depth, expected), 0.0);
}

TEST(DepthPipeline, DecimationGivesTheGridOfEveryDthPixel) {
  auto model = random_model(true);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  DepthSettings s;
  s.decimation = 3;
  DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  DepthPipeline::cloud(out, s);
  ASSERT_EQ(out.points.type(), CV_32FC3);
  EXPECT_EQ(out.points.rows, (96 + 2) / 3);   // 32
  EXPECT_EQ(out.points.cols, (320 + 2) / 3);  // 107
  ASSERT_EQ(out.colors.size(), cv::Size(320, 96));
  ASSERT_EQ(out.point_colors.size(), out.points.size());
  const double fx = 0.58 * kW / 2, fy = 1.92 * kH / 2, cx = 159.5, cy = 47.5;
  double worst = 0;
  int colour_mismatches = 0;
  for (int i = 0; i < out.points.rows; ++i)
    for (int j = 0; j < out.points.cols; ++j) {
      const int v = i * 3, u = j * 3;
      const double z = out.depth.at<float>(v, u);
      const cv::Vec3f p = out.points.at<cv::Vec3f>(i, j);
      EXPECT_EQ(p[2], float(z));
      worst = std::max(
          {worst, std::abs(p[0] - (u - cx) * z / fx) / z, std::abs(p[1] - (v - cy) * z / fy) / z});
      colour_mismatches += out.point_colors.at<cv::Vec3b>(i, j) != out.colors.at<cv::Vec3b>(v, u);
    }
  EXPECT_LE(worst, 1e-5);
  EXPECT_EQ(colour_mismatches, 0);
}

TEST(DepthPipeline, EdgeThresholdDropsCloudPointsAtDepthStepsAndKeepsTheDepthImage) {
  // A frame's depth set by hand: 10 m left of column 160, 30 m right of it.
  DepthFrame f;
  f.K = {320, 96, 185.6, 184.3, 159.5, 47.5};
  f.depth = cv::Mat(96, 320, CV_32FC1, cv::Scalar(10.f));
  f.depth(cv::Rect(160, 0, 160, 96)).setTo(30.f);
  DepthSettings s;
  s.cloud_colors = false;
  s.edge_threshold = 0.5;  // 30 vs 10: 200 % of the nearer
  DepthPipeline::cloud(f, s);
  int nan = 0, nan_off_edge = 0;
  for (int v = 0; v < 96; ++v)
    for (int u = 0; u < 320; ++u) {
      const bool gone = std::isnan(f.points.at<cv::Vec3f>(v, u)[2]);
      nan += gone;
      nan_off_edge += gone && u != 159 && u != 160;
    }
  EXPECT_EQ(nan, 2 * 96);  // columns 159 and 160, both sides of the step
  EXPECT_EQ(nan_off_edge, 0);
  EXPECT_EQ(count_nan(f.depth), 0);  // depth/image keeps them
  s.edge_threshold = 3.0;            // a larger step than this one only
  DepthPipeline::cloud(f, s);
  EXPECT_EQ(count_nan(f.points.reshape(1)), 0);
}

// flip_confidence: min(d, d') / max(d, d') of the depth and the mirrored image's depth
// mirrored back (the mirror written out here pixel by pixel), at the model's and at the
// input's size; min_confidence drops exactly the cloud points below it and keeps the depth
// image; without flip_confidence nothing is computed or dropped.
TEST(DepthPipeline, FlipConfidenceIsTheAgreementWithTheMirroredImagesDepth) {
  auto model = random_model(true);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  cv::Mat mirrored(image.size(), image.type());
  for (int v = 0; v < image.rows; ++v)
    for (int u = 0; u < image.cols; ++u)
      mirrored.at<cv::Vec3b>(v, u) = image.at<cv::Vec3b>(v, image.cols - 1 - u);
  for (const bool input_size : {false, true}) {
    DepthSettings s;
    s.output_input_size = input_size;
    s.cloud_colors = false;
    s.flip_confidence = true;
    DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
    const cv::Mat d = model_depth(*model, image, ColorOrder::kRGB, input_size);
    const cv::Mat dm = model_depth(*model, mirrored, ColorOrder::kRGB, input_size);
    ASSERT_EQ(out.confidence.type(), CV_32FC1);
    ASSERT_EQ(out.confidence.size(), d.size());
    cv::Mat want(d.size(), CV_32FC1);
    for (int v = 0; v < d.rows; ++v)
      for (int u = 0; u < d.cols; ++u) {
        const float a = d.at<float>(v, u), b = dm.at<float>(v, d.cols - 1 - u);
        want.at<float>(v, u) = std::min(a, b) / std::max(a, b);
      }
    EXPECT_LE(max_abs_diff(out.confidence, want), 1e-6) << input_size;
    double lo = 1, hi = 0;
    cv::minMaxLoc(out.confidence, &lo, &hi);
    EXPECT_GT(lo, 0.0);
    EXPECT_LE(hi, 1.0);
    EXPECT_LT(lo, 0.99);  // an untrained network's two depths disagree somewhere (0.956)
    // The cloud without the points below the median confidence.
    std::vector<float> c(out.confidence.begin<float>(), out.confidence.end<float>());
    std::nth_element(c.begin(), c.begin() + c.size() / 2, c.end());
    s.min_confidence = c[c.size() / 2];
    s.min_depth = s.max_depth = 0;
    DepthPipeline::cloud(out, s);
    int wrong = 0, dropped = 0;
    for (int v = 0; v < d.rows; ++v)
      for (int u = 0; u < d.cols; ++u) {
        const bool gone = std::isnan(out.points.at<cv::Vec3f>(v, u)[2]);
        dropped += gone;
        wrong += gone != (want.at<float>(v, u) < s.min_confidence);
      }
    EXPECT_EQ(wrong, 0) << input_size;
    EXPECT_NEAR(double(dropped) / d.total(), 0.5, 0.01);
    EXPECT_EQ(count_nan(out.depth), 0);  // depth/image keeps them
  }
  DepthSettings off;
  off.min_confidence = 0.99;  // no effect without flip_confidence
  off.cloud_colors = false;
  DepthFrame plain = pipeline.run(image, ColorOrder::kRGB, camera_K(), off);
  EXPECT_TRUE(plain.confidence.empty());
  DepthPipeline::cloud(plain, off);
  EXPECT_EQ(count_nan(plain.points.reshape(1)), 0);
}

TEST(DepthPipeline, CloudColoursAtModelSizeAreTheNetworkInput) {
  auto model = random_model(true);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  DepthSettings s;
  DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  DepthPipeline::cloud(out, s);
  ASSERT_EQ(out.colors.type(), CV_8UC3);
  ASSERT_EQ(out.colors.size(), cv::Size(320, 96));
  // What the network saw, [1, 3, 96, 320] RGB in [0, 1], as 8-bit BGR.
  const torch::Tensor in = model->preprocess(image, ColorOrder::kRGB).contiguous();
  auto a = in.accessor<float, 4>();
  int worst = 0;
  for (int v = 0; v < 96; ++v)
    for (int u = 0; u < 320; ++u)
      for (int c = 0; c < 3; ++c) {
        // Nearest level, ties to even (the rounding of the default floating-point mode).
        const int want = std::clamp(int(std::lrint(a[0][2 - c][v][u] * 255.0f)), 0, 255);
        worst = std::max(worst, std::abs(out.colors.at<cv::Vec3b>(v, u)[c] - want));
      }
  EXPECT_EQ(worst, 0);
  EXPECT_EQ(cv::norm(out.point_colors, out.colors, cv::NORM_INF), 0.0);  // decimation 1
}

TEST(DepthPipeline, InputSizeOutputCropsAndPaintsWithTheCroppedCameraImage) {
  auto model = random_model(true);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  const cv::Rect crop(0, 16, 640, 160);
  DepthSettings s;
  s.crop = crop;
  s.output_input_size = true;
  DepthFrame out = pipeline.run(image, ColorOrder::kBGR, camera_K(), s);
  ASSERT_EQ(out.depth.size(), cv::Size(640, 160));
  EXPECT_EQ(max_abs_diff(out.depth, model_depth(*model, image(crop), ColorOrder::kBGR, true)), 0.0);
  EXPECT_DOUBLE_EQ(out.K.fx, 0.58 * kW);
  EXPECT_DOUBLE_EQ(out.K.cx, 0.5 * kW - 0.5);
  EXPECT_DOUBLE_EQ(out.K.cy, 0.5 * kH - 0.5 - 16);
  DepthPipeline::cloud(out, s);
  EXPECT_EQ(cv::norm(out.colors, image(crop), cv::NORM_INF), 0.0);  // bgr8 in, bgr8 out

  // RGB in: the same pixels with red and blue swapped.
  out = pipeline.run(image, ColorOrder::kRGB, camera_K(), s);
  DepthPipeline::cloud(out, s);
  cv::Mat swapped;
  cv::Mat channels[3];
  cv::split(image(crop), channels);
  std::swap(channels[0], channels[2]);
  cv::merge(channels, 3, swapped);
  EXPECT_EQ(cv::norm(out.colors, swapped, cv::NORM_INF), 0.0);

  s.cloud_colors = false;  // ~publish_rgb false: points only
  DepthPipeline::cloud(out, s);
  EXPECT_EQ(out.points.size(), cv::Size(640, 160));
  EXPECT_TRUE(out.colors.empty());
  EXPECT_TRUE(out.point_colors.empty());
}

TEST(DepthPipeline, CropThatDoesNotFitIsNamed) {
  EXPECT_EQ(crop_error(cv::Rect(), cv::Size(640, 192)), "");
  EXPECT_EQ(crop_error(cv::Rect(0, 32, 640, 160), cv::Size(640, 192)), "");
  EXPECT_EQ(crop_error(cv::Rect(0, 40, 640, 160), cv::Size(640, 192)),
            "crop 640x160+0+40 does not fit the image 640x192");
  DepthPipeline pipeline(random_model(true), ScaleMode::kNone);
  DepthSettings s;
  s.crop = cv::Rect(0, 40, 640, 160);
  EXPECT_THROW(pipeline.run(camera_image(), ColorOrder::kRGB, camera_K(), s),
               std::invalid_argument);
}

TEST(DepthPipeline, SwappedWeightsServeTheNextFrame) {
  auto metric = random_model(true);
  DepthPipeline pipeline(metric, ScaleMode::kNone);
  const cv::Mat image = camera_image();
  EXPECT_TRUE(pipeline.run(image, ColorOrder::kRGB, camera_K(), DepthSettings()).metric);
  auto relative = random_model(false, 5.4);
  pipeline.set_model(relative);
  const DepthFrame out = pipeline.run(image, ColorOrder::kRGB, camera_K(), DepthSettings());
  EXPECT_FALSE(out.metric);
  EXPECT_EQ(max_abs_diff(out.relative, model_depth(*relative, image, ColorOrder::kRGB)), 0.0);
  EXPECT_THROW(pipeline.set_model(nullptr), std::invalid_argument);
}
