// sensor_msgs <-> OpenCV for the depth nodelet: checked views of camera images,
// camera_info <-> intrinsics, and the 32FC1 / bgr8 output images. Every check returns
// a message naming what is wrong, so the nodelet can log it and drop the frame.
#pragma once

#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <opencv2/core.hpp>
#include <string>

#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/infer/depth_model.h"

namespace rcvc_depth {
namespace ros_layer {

// A cv::Mat over msg.data (no copy: keep the message alive) and its channel order.
// Accepts rgb8, bgr8, rgba8, bgra8, mono8 and their 16-bit variants (little-endian).
// Returns "" on success, otherwise the reason (encoding named, sizes given).
std::string image_to_mat(const sensor_msgs::Image& msg, cv::Mat* mat, core::ColorOrder* order);

// A bgr8 copy of a checked image (gray replicated, 16-bit scaled to 8-bit), for the
// colours of the point cloud.
cv::Mat to_bgr8(const cv::Mat& image, core::ColorOrder order);

// "" when `info` can serve `image`: K with fx, fy > 0 and, when info gives a size,
// the same width and height as the image.
std::string check_camera_info(const sensor_msgs::CameraInfo& info, const sensor_msgs::Image& image);

// The projection of the image: P's (rectified) intrinsics when P is set, as
// image_geometry and depth_image_proc read them, otherwise K's.
core::PinholeIntrinsics intrinsics_from(const sensor_msgs::CameraInfo& info);

// camera_info for `crop` of the image resized to out_width x out_height: K and P mapped
// by core::crop_and_resize (P's Tx, Ty scale with its fx, fy), D and R kept, binning
// and roi reset because the output is a full image of its own. Empty crop = whole image.
sensor_msgs::CameraInfo scaled_camera_info(const sensor_msgs::CameraInfo& in, int out_width,
                                           int out_height, const cv::Rect& crop);

// Messages that copy `header`: 32FC1 metres (REP 118) and bgr8.
sensor_msgs::ImagePtr depth_image_msg(const std_msgs::Header& header, const cv::Mat& depth);
sensor_msgs::ImagePtr bgr8_image_msg(const std_msgs::Header& header, const cv::Mat& bgr);

}  // namespace ros_layer
}  // namespace rcvc_depth
