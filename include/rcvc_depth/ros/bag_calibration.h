// rcvc_bag_extract's camera model: what a bag's camera_info makes of the written images
// (intrinsics after rectification, and the rectification maps of a distorted camera).
#pragma once

#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <opencv2/core.hpp>
#include <string>

#include "rcvc_depth/core/geometry/pinhole.h"

namespace rcvc_depth {
namespace ros_layer {

// The camera model of the written images: intrinsics after rectification, and the
// rectification maps when the camera is distorted.
struct Calibration {
  core::PinholeIntrinsics camera;
  cv::Mat map1, map2;  // empty: the images are written as they are
};

// The same camera (size, distortion, K, R, P): a change of camera starts a new drive.
bool same_info(const sensor_msgs::CameraInfo& a, const sensor_msgs::CameraInfo& b);

// The written camera: P's intrinsics when P is set, else K's (image_geometry's rule, as the
// depth nodelet reads camera_info); for a distorted camera, the maps onto it (plumb_bob and
// rational_polynomial with 4, 5, 8, 12 or 14 coefficients, equidistant with 4). Binning, a
// region of interest, a distorted camera with `allow_rectify` false, or a model that cannot
// be rectified are a BagExtractError naming `where`.
Calibration calibration_from(const sensor_msgs::CameraInfo& info, const sensor_msgs::Image& img,
                             bool allow_rectify, const std::string& where);

}  // namespace ros_layer
}  // namespace rcvc_depth
