// Message conversions of the depth nodelet, without a master: checked image views,
// camera_info scaling, and PointCloud2 clouds (organized, NaN, rgb, voxel grid, tf).
#include <gtest/gtest.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>
#include <sensor_msgs/image_encodings.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/ros/cloud_conversions.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rl = rcvc_depth::ros_layer;
namespace core = rcvc_depth::core;
namespace enc = sensor_msgs::image_encodings;

namespace {

sensor_msgs::Image image(const std::string& encoding, uint32_t w, uint32_t h, uint32_t bpp) {
  sensor_msgs::Image m;
  m.encoding = encoding;
  m.width = w;
  m.height = h;
  m.step = w * bpp;
  m.data.assign(static_cast<size_t>(m.step) * h, 7);
  return m;
}

sensor_msgs::CameraInfo info(uint32_t w, uint32_t h) {
  sensor_msgs::CameraInfo c;
  c.width = w;
  c.height = h;
  c.K = {0.58 * w, 0, w / 2.0 - 0.5, 0, 1.92 * h, h / 2.0 - 0.5, 0, 0, 1};
  c.P = {0.58 * w, 0, w / 2.0 - 0.5, -0.3, 0, 1.92 * h, h / 2.0 - 0.5, 0, 0, 0, 1, 0};
  return c;
}

}  // namespace

TEST(ImageToMat, AcceptsColourGrayAnd16BitEncodings) {
  struct Case {
    std::string encoding;
    uint32_t bpp;
    int type;
    core::ColorOrder order;
  };
  const Case cases[] = {{enc::RGB8, 3, CV_8UC3, core::ColorOrder::kRGB},
                        {enc::BGR8, 3, CV_8UC3, core::ColorOrder::kBGR},
                        {enc::RGBA8, 4, CV_8UC4, core::ColorOrder::kRGB},
                        {enc::BGRA8, 4, CV_8UC4, core::ColorOrder::kBGR},
                        {enc::MONO8, 1, CV_8UC1, core::ColorOrder::kRGB},
                        {enc::RGB16, 6, CV_16UC3, core::ColorOrder::kRGB},
                        {enc::BGRA16, 8, CV_16UC4, core::ColorOrder::kBGR},
                        {enc::MONO16, 2, CV_16UC1, core::ColorOrder::kRGB}};
  for (const Case& c : cases) {
    sensor_msgs::Image m = image(c.encoding, 5, 3, c.bpp);
    m.step += 4;  // padded rows are fine
    m.data.resize(m.step * m.height);
    cv::Mat mat;
    core::ColorOrder order;
    EXPECT_EQ(rl::image_to_mat(m, &mat, &order), "") << c.encoding;
    EXPECT_EQ(mat.type(), c.type) << c.encoding;
    EXPECT_EQ(mat.step[0], m.step) << c.encoding;
    EXPECT_EQ(order, c.order) << c.encoding;
    EXPECT_EQ(rl::to_bgr8(mat, order).type(), CV_8UC3) << c.encoding;
  }
}

// Channel order and bit depth by value: one random picture written in every accepted colour
// encoding reads back as the same colours (to_bgr8, what the cloud is painted with) and
// gives the network the same input tensor (DepthModel::preprocess); mono is the grey level
// in all three channels. 16-bit values are the 8-bit ones x 257 (full scale to full scale).
TEST(ImageToMat, EveryEncodingGivesTheSameColoursAndNetworkInput) {
  const int w = 8, h = 6;
  cv::Mat rgb(h, w, CV_8UC3);
  cv::randu(rgb, 0, 256);
  auto encode = [&](const std::string& encoding) {
    const int ch = enc::numChannels(encoding), bytes = enc::bitDepth(encoding) / 8;
    // Source channel (index into R, G, B; 3 = alpha) of each output channel.
    std::vector<int> from;
    if (encoding == enc::RGB8 || encoding == enc::RGB16) from = {0, 1, 2};
    if (encoding == enc::BGR8 || encoding == enc::BGR16) from = {2, 1, 0};
    if (encoding == enc::RGBA8 || encoding == enc::RGBA16) from = {0, 1, 2, 3};
    if (encoding == enc::BGRA8 || encoding == enc::BGRA16) from = {2, 1, 0, 3};
    sensor_msgs::Image m = image(encoding, w, h, ch * bytes);
    for (int v = 0; v < h; ++v)
      for (int u = 0; u < w; ++u)
        for (int c = 0; c < ch; ++c) {
          const cv::Vec3b p = rgb.at<cv::Vec3b>(v, u);
          const int value = from[c] == 3 ? 255 : p[from[c]];
          uint8_t* dst = &m.data[v * m.step + (u * ch + c) * bytes];
          if (bytes == 1) {
            *dst = static_cast<uint8_t>(value);
          } else {
            const uint16_t v16 = static_cast<uint16_t>(value * 257);
            std::memcpy(dst, &v16, 2);  // is_bigendian = 0: host order here
          }
        }
    return m;
  };
  core::ModelCard card;
  card.width = 64;
  card.height = 64;
  card.num_layers = 18;
  torch::manual_seed(0);
  const core::DepthModel model(card);
  cv::Mat expected_bgr;
  cv::cvtColor(rgb, expected_bgr, cv::COLOR_RGB2BGR);
  const torch::Tensor reference = model.preprocess(rgb, core::ColorOrder::kRGB);
  for (const std::string e : {enc::RGB8, enc::BGR8, enc::RGBA8, enc::BGRA8, enc::RGB16, enc::BGR16,
                              enc::RGBA16, enc::BGRA16}) {
    const sensor_msgs::Image m = encode(e);
    cv::Mat mat;
    core::ColorOrder order;
    ASSERT_EQ(rl::image_to_mat(m, &mat, &order), "") << e;
    const cv::Mat bgr = rl::to_bgr8(mat, order);
    EXPECT_EQ(cv::norm(bgr, expected_bgr, cv::NORM_INF), 0.0) << e << ": colours differ";
    const double d = (model.preprocess(mat, order) - reference).abs().max().item<double>();
    EXPECT_LT(d, 1e-6) << e << ": the network sees another input";
  }
  // Mono: the grey level replicated.
  cv::Mat gray;
  cv::cvtColor(rgb, gray, cv::COLOR_RGB2GRAY);
  for (const std::string e : {enc::MONO8, enc::MONO16}) {
    sensor_msgs::Image m = image(e, w, h, enc::bitDepth(e) / 8);
    for (int v = 0; v < h; ++v)
      for (int u = 0; u < w; ++u) {
        const int g = gray.at<uint8_t>(v, u);
        if (e == enc::MONO8) {
          m.data[v * m.step + u] = static_cast<uint8_t>(g);
        } else {
          const uint16_t g16 = static_cast<uint16_t>(g * 257);
          std::memcpy(&m.data[v * m.step + 2 * u], &g16, 2);
        }
      }
    cv::Mat mat;
    core::ColorOrder order;
    ASSERT_EQ(rl::image_to_mat(m, &mat, &order), "") << e;
    cv::Mat expected;
    cv::cvtColor(gray, expected, cv::COLOR_GRAY2BGR);
    EXPECT_EQ(cv::norm(rl::to_bgr8(mat, order), expected, cv::NORM_INF), 0.0) << e;
    const torch::Tensor x = model.preprocess(mat, order);
    EXPECT_EQ(x.size(1), 3) << e;
    EXPECT_LT((x.select(1, 0) - x.select(1, 2)).abs().max().item<double>(), 1e-7) << e;
  }
}

// DepthModel::preprocess equals the plain order of operations (to RGB at the camera's size,
// to float, resize) for shrinking and enlarging, every depth: a shrink (core/area_resize: the
// area average straight from the camera's pixels) to a few float32 ulps, an enlargement
// exactly for colour and to one ulp for grey.
TEST(Preprocess, EqualsConvertThenResize) {
  core::ModelCard card;
  card.width = 320;
  card.height = 96;
  torch::manual_seed(0);
  const core::DepthModel model(card);
  cv::RNG rng(5);
  for (const cv::Size size : {cv::Size(1936, 1216), cv::Size(640, 192), cv::Size(200, 60)}) {
    for (const int type : {CV_8UC1, CV_8UC3, CV_8UC4, CV_16UC3, CV_32FC3}) {
      for (const core::ColorOrder order : {core::ColorOrder::kRGB, core::ColorOrder::kBGR}) {
        cv::Mat image(size, type);
        if (CV_MAT_DEPTH(type) == CV_32F)
          rng.fill(image, cv::RNG::UNIFORM, 0.0, 1.0);
        else
          rng.fill(image, cv::RNG::UNIFORM, 0, CV_MAT_DEPTH(type) == CV_8U ? 256 : 65536);
        const bool bgr = order == core::ColorOrder::kBGR;
        cv::Mat rgb;
        if (image.channels() == 1)
          cv::cvtColor(image, rgb, cv::COLOR_GRAY2RGB);
        else if (image.channels() == 4)
          cv::cvtColor(image, rgb, bgr ? cv::COLOR_BGRA2RGB : cv::COLOR_RGBA2RGB);
        else if (bgr)
          cv::cvtColor(image, rgb, cv::COLOR_BGR2RGB);
        else
          rgb = image;
        const double scale = CV_MAT_DEPTH(type) == CV_8U    ? 1.0 / 255.0
                             : CV_MAT_DEPTH(type) == CV_16U ? 1.0 / 65535.0
                                                            : 1.0;
        cv::Mat f, resized;
        rgb.convertTo(f, CV_32FC3, scale);
        const bool shrink = f.cols > card.width || f.rows > card.height;
        cv::resize(f, resized, cv::Size(card.width, card.height), 0, 0,
                   shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
        const torch::Tensor expected =
            torch::from_blob(resized.data, {1, card.height, card.width, 3}, torch::kFloat32)
                .permute({0, 3, 1, 2});
        const double d = (model.preprocess(image, order) - expected).abs().max().item<double>();
        // A shrink sums the same products in another order (values in [0, 1]: 1.2e-7 is one
        // ulp of 1). Enlarging, grey is resized as one channel and replicated after: OpenCV's
        // kernel for one channel rounds differently, by at most one ulp.
        EXPECT_LE(d, shrink ? 6e-7 : type == CV_8UC1 ? 1.2e-7 : 0.0)
            << size << " type " << type << (bgr ? " bgr" : " rgb");
      }
    }
  }
}

TEST(ImageToMat, NamesWhatIsWrong) {
  cv::Mat mat;
  core::ColorOrder order;
  const auto err = [&](const sensor_msgs::Image& m) { return rl::image_to_mat(m, &mat, &order); };
  EXPECT_NE(err(image("bayer_rggb8", 4, 4, 1)).find("unsupported encoding 'bayer_rggb8'"),
            std::string::npos);
  EXPECT_NE(err(image("32FC1", 4, 4, 4)).find("'32FC1'"), std::string::npos);
  sensor_msgs::Image short_step = image(enc::RGB8, 10, 4, 3);
  short_step.step = 20;
  EXPECT_NE(err(short_step).find("step 20 is shorter than width x pixel size = 30"),
            std::string::npos);
  EXPECT_NE(err(image(enc::RGB8, 0, 0, 3)).find("empty image"), std::string::npos);
  sensor_msgs::Image truncated = image(enc::MONO8, 10, 4, 1);
  truncated.data.resize(25);
  EXPECT_NE(err(truncated).find("data holds 25 bytes"), std::string::npos);
  sensor_msgs::Image big = image(enc::MONO16, 4, 4, 2);
  big.is_bigendian = 1;
  EXPECT_NE(err(big).find("big-endian"), std::string::npos);
}

TEST(CameraInfoCheck, RejectsZeroKAndSizeMismatch) {
  const sensor_msgs::Image im = image(enc::RGB8, 640, 192, 3);
  EXPECT_EQ(rl::check_camera_info(info(640, 192), im), "");
  sensor_msgs::CameraInfo zero = info(640, 192);
  zero.K.fill(0.0);
  EXPECT_NE(rl::check_camera_info(zero, im).find("K has fx = 0"), std::string::npos);
  EXPECT_NE(rl::check_camera_info(info(320, 96), im)
                .find("image 640x192 does not match "
                      "camera_info 320x96"),
            std::string::npos);
}

TEST(ScaledCameraInfo, KAndPFollowTheOutputSize) {
  const sensor_msgs::CameraInfo in = info(640, 192);
  const sensor_msgs::CameraInfo out = rl::scaled_camera_info(in, 320, 96, cv::Rect());
  EXPECT_EQ(out.width, 320u);
  EXPECT_EQ(out.height, 96u);
  EXPECT_DOUBLE_EQ(out.K[0], in.K[0] / 2);
  EXPECT_DOUBLE_EQ(out.K[4], in.K[4] / 2);
  EXPECT_DOUBLE_EQ(out.K[2], (in.K[2] + 0.5) / 2 - 0.5);
  EXPECT_DOUBLE_EQ(out.K[5], (in.K[5] + 0.5) / 2 - 0.5);
  EXPECT_DOUBLE_EQ(out.P[0], out.K[0]);
  EXPECT_DOUBLE_EQ(out.P[3], in.P[3] / 2);  // baseline term scales with fx
  EXPECT_EQ(out.D, in.D);
  const sensor_msgs::CameraInfo crop = rl::scaled_camera_info(in, 600, 160, {20, 0, 600, 160});
  EXPECT_DOUBLE_EQ(crop.K[0], in.K[0]);
  EXPECT_DOUBLE_EQ(crop.K[2], in.K[2] - 20);
  EXPECT_DOUBLE_EQ(crop.K[5], in.K[5]);
  const core::PinholeIntrinsics k = rl::intrinsics_from(out);
  EXPECT_DOUBLE_EQ(k.fx, out.P[0]);
  EXPECT_DOUBLE_EQ(k.cy, out.P[6]);
}

TEST(MakeCloud, OrganizedWithNanAndRgb) {
  cv::Mat xyz(2, 3, CV_32FC3, cv::Scalar(1.0f, 2.0f, 3.0f));
  const float nan = std::numeric_limits<float>::quiet_NaN();
  xyz.at<cv::Vec3f>(1, 2) = cv::Vec3f(nan, nan, nan);
  cv::Mat bgr(2, 3, CV_8UC3, cv::Scalar(10, 20, 30));
  std_msgs::Header h;
  h.frame_id = "camera_optical_frame";
  h.stamp = ros::Time(42, 5);
  const sensor_msgs::PointCloud2Ptr msg = rl::make_cloud(h, xyz, bgr, {});
  EXPECT_EQ(msg->header.stamp, h.stamp);
  EXPECT_EQ(msg->header.frame_id, h.frame_id);
  EXPECT_EQ(msg->height, 2u);
  EXPECT_EQ(msg->width, 3u);
  EXPECT_FALSE(msg->is_dense);
  pcl::PointCloud<pcl::PointXYZRGB> cloud;
  pcl::fromROSMsg(*msg, cloud);
  EXPECT_TRUE(std::isnan(cloud.at(2, 1).z));
  EXPECT_FLOAT_EQ(cloud.at(0, 0).z, 3.0f);
  EXPECT_EQ(cloud.at(0, 0).r, 30);
  EXPECT_EQ(cloud.at(0, 0).b, 10);
  const sensor_msgs::PointCloud2Ptr plain = rl::make_cloud(h, xyz, cv::Mat(), {});
  bool has_rgb = false;
  for (const auto& f : plain->fields) has_rgb |= f.name == "rgb";
  EXPECT_FALSE(has_rgb);
}

TEST(MakeCloud, VoxelGridAndTransform) {
  cv::Mat xyz(10, 10, CV_32FC3);
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 10; ++j) xyz.at<cv::Vec3f>(i, j) = cv::Vec3f(0.01f * j, 0.01f * i, 5.0f);
  rl::CloudOptions o;
  o.voxel_leaf = 0.05;
  const auto down = rl::make_cloud(std_msgs::Header(), xyz, cv::Mat(), o);
  EXPECT_EQ(down->height, 1u);
  EXPECT_EQ(down->width, 4u);  // 0.00..0.09 in x and y: 2 x 2 voxels
  rl::CloudOptions t;
  t.transform = Eigen::Isometry3d(Eigen::Translation3d(0, 0, 1.0));
  pcl::PointCloud<pcl::PointXYZ> moved;
  pcl::fromROSMsg(*rl::make_cloud(std_msgs::Header(), xyz, cv::Mat(), t), moved);
  EXPECT_FLOAT_EQ(moved.at(3, 2).z, 6.0f);
  EXPECT_EQ(moved.height, 10u);
}
