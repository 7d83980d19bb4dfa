// Images are converted here by hand, not with cv_bridge (dropped from package.xml and
// CMakeLists.txt, where it was declared and never used): what the nodelet accepts and how
// it refuses is part of its behaviour (test_depth_conversions). It takes exactly the 8- and
// 16-bit rgb/bgr/rgba/bgra/mono encodings as a view of the message (no copy) plus their
// channel order for DepthModel, and drops any other frame with a message naming the
// encoding, sizes, step or byte count. cv_bridge would accept more (bayer, yuv422, float
// images) and throw its own texts, so it would need these checks in front of it anyway;
// the outputs are two plain encodings (32FC1, bgr8) written in a few lines.
#include "rcvc_depth/ros/image_conversions.h"

#include <sensor_msgs/image_encodings.h>

#include <boost/make_shared.hpp>
#include <cstring>

#include "rcvc_depth/core/infer/depth_pipeline.h"

namespace rcvc_depth {
namespace ros_layer {

namespace enc = sensor_msgs::image_encodings;

namespace {

std::string size_text(uint32_t w, uint32_t h) {
  return std::to_string(w) + "x" + std::to_string(h);
}

}  // namespace

std::string image_to_mat(const sensor_msgs::Image& msg, cv::Mat* mat, core::ColorOrder* order) {
  const std::string& e = msg.encoding;
  int channels = 0, depth = 0;
  core::ColorOrder o = core::ColorOrder::kRGB;
  if (e == enc::RGB8 || e == enc::BGR8 || e == enc::RGBA8 || e == enc::BGRA8 || e == enc::MONO8) {
    depth = CV_8U;
  } else if (e == enc::RGB16 || e == enc::BGR16 || e == enc::RGBA16 || e == enc::BGRA16 ||
             e == enc::MONO16) {
    depth = CV_16U;
  } else {
    return "unsupported encoding '" + e +
           "' (need rgb8, bgr8, rgba8, bgra8, mono8 or a 16-bit variant)";
  }
  if (e == enc::MONO8 || e == enc::MONO16)
    channels = 1;
  else if (e == enc::RGB8 || e == enc::BGR8 || e == enc::RGB16 || e == enc::BGR16)
    channels = 3;
  else
    channels = 4;
  if (e == enc::BGR8 || e == enc::BGRA8 || e == enc::BGR16 || e == enc::BGRA16)
    o = core::ColorOrder::kBGR;
  if (msg.width == 0 || msg.height == 0 || msg.data.empty())
    return "empty image (" + size_text(msg.width, msg.height) + ", " +
           std::to_string(msg.data.size()) + " bytes, encoding '" + e + "')";
  const size_t bytes_per_pixel = channels * (depth == CV_16U ? 2 : 1);
  const size_t row_bytes = static_cast<size_t>(msg.width) * bytes_per_pixel;
  if (msg.step < row_bytes)
    return "step " + std::to_string(msg.step) +
           " is shorter than width x pixel size = " + std::to_string(row_bytes) + " bytes (" +
           size_text(msg.width, msg.height) + " '" + e + "')";
  if (msg.data.size() < static_cast<size_t>(msg.step) * msg.height)
    return "data holds " + std::to_string(msg.data.size()) + " bytes, step x height needs " +
           std::to_string(static_cast<size_t>(msg.step) * msg.height) + " ('" + e + "')";
  if (depth == CV_16U && msg.is_bigendian)
    return "big-endian 16-bit image ('" + e + "') is not supported";
  *mat = cv::Mat(static_cast<int>(msg.height), static_cast<int>(msg.width),
                 CV_MAKETYPE(depth, channels), const_cast<uint8_t*>(msg.data.data()), msg.step);
  *order = o;
  return "";
}

cv::Mat to_bgr8(const cv::Mat& image, core::ColorOrder order) {
  return core::to_bgr8(image, order);  // the cloud's colours: core/infer/depth_pipeline
}

std::string check_camera_info(const sensor_msgs::CameraInfo& info,
                              const sensor_msgs::Image& image) {
  if (!(info.K[0] > 0.0) || !(info.K[4] > 0.0))
    return "camera_info K has fx = " + std::to_string(info.K[0]) +
           ", fy = " + std::to_string(info.K[4]) +
           " (uncalibrated camera?): cannot make depth or points";
  if ((info.width != 0 || info.height != 0) &&
      (info.width != image.width || info.height != image.height))
    return "image " + size_text(image.width, image.height) + " does not match camera_info " +
           size_text(info.width, info.height) + " (did the image size change mid-stream?)";
  return "";
}

core::PinholeIntrinsics intrinsics_from(const sensor_msgs::CameraInfo& info) {
  core::PinholeIntrinsics k;
  k.width = static_cast<int>(info.width);
  k.height = static_cast<int>(info.height);
  const bool use_p = info.P[0] > 0.0 && info.P[5] > 0.0;  // image_geometry's convention
  k.fx = use_p ? info.P[0] : info.K[0];
  k.fy = use_p ? info.P[5] : info.K[4];
  k.cx = use_p ? info.P[2] : info.K[2];
  k.cy = use_p ? info.P[6] : info.K[5];
  return k;
}

sensor_msgs::CameraInfo scaled_camera_info(const sensor_msgs::CameraInfo& in, int out_width,
                                           int out_height, const cv::Rect& crop) {
  sensor_msgs::CameraInfo m = in;
  core::PinholeIntrinsics k{
      static_cast<int>(in.width), static_cast<int>(in.height), in.K[0], in.K[4], in.K[2], in.K[5]};
  const cv::Rect r = crop.area() > 0 ? crop : cv::Rect(0, 0, k.width, k.height);
  const core::PinholeIntrinsics ko = core::crop_and_resize(k, r, out_width, out_height);
  m.width = out_width;
  m.height = out_height;
  m.K = {ko.fx, 0.0, ko.cx, 0.0, ko.fy, ko.cy, 0.0, 0.0, 1.0};
  if (in.P[0] > 0.0 && in.P[5] > 0.0) {
    const core::PinholeIntrinsics p{k.width, k.height, in.P[0], in.P[5], in.P[2], in.P[6]};
    const core::PinholeIntrinsics po = core::crop_and_resize(p, r, out_width, out_height);
    const double sx = po.fx / p.fx, sy = po.fy / p.fy;
    m.P = {po.fx, 0.0,          po.cx, in.P[3] * sx, 0.0, po.fy,
           po.cy, in.P[7] * sy, 0.0,   0.0,          1.0, in.P[11]};
  } else {
    m.P = {ko.fx, 0.0, ko.cx, 0.0, 0.0, ko.fy, ko.cy, 0.0, 0.0, 0.0, 1.0, 0.0};
  }
  m.binning_x = m.binning_y = 0;
  m.roi = sensor_msgs::RegionOfInterest();
  return m;
}

namespace {

// A continuous copy of `mat` (rows padded to nothing) as an Image of `encoding`.
sensor_msgs::ImagePtr image_msg(const std_msgs::Header& header, const cv::Mat& mat,
                                const std::string& encoding) {
  auto m = boost::make_shared<sensor_msgs::Image>();
  m->header = header;
  m->encoding = encoding;
  m->height = mat.rows;
  m->width = mat.cols;
  m->is_bigendian = 0;
  m->step = static_cast<uint32_t>(mat.cols * mat.elemSize());
  m->data.resize(static_cast<size_t>(m->step) * mat.rows);
  for (int v = 0; v < mat.rows; ++v)
    std::memcpy(&m->data[static_cast<size_t>(v) * m->step], mat.ptr(v), m->step);
  return m;
}

}  // namespace

sensor_msgs::ImagePtr depth_image_msg(const std_msgs::Header& header, const cv::Mat& depth) {
  return image_msg(header, depth, enc::TYPE_32FC1);
}

sensor_msgs::ImagePtr bgr8_image_msg(const std_msgs::Header& header, const cv::Mat& bgr) {
  return image_msg(header, bgr, enc::BGR8);
}

}  // namespace ros_layer
}  // namespace rcvc_depth
