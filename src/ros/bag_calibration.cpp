#include "rcvc_depth/ros/bag_calibration.h"

#include <algorithm>
#include <opencv2/calib3d.hpp>
#include <sstream>

#include "rcvc_depth/ros/bag_extract.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {

bool same_info(const sensor_msgs::CameraInfo& a, const sensor_msgs::CameraInfo& b) {
  return a.width == b.width && a.height == b.height && a.distortion_model == b.distortion_model &&
         a.D == b.D && a.K == b.K && a.R == b.R && a.P == b.P;
}

Calibration calibration_from(const sensor_msgs::CameraInfo& info, const sensor_msgs::Image& img,
                             bool allow_rectify, const std::string& where) {
  if (info.binning_x > 1 || info.binning_y > 1 ||
      (info.roi.width > 0 && (info.roi.x_offset || info.roi.y_offset ||
                              info.roi.width != img.width || info.roi.height != img.height))) {
    throw BagExtractError("camera_info on " + where +
                          ": binning or a region of interest is set; only full images are "
                          "supported (record the camera without binning / ROI)");
  }
  // The written camera: P's intrinsics when P is set, else K's (image_geometry's rule, as
  // the depth nodelet reads camera_info); for a distorted camera, what it is rectified onto.
  Calibration c;
  c.camera = intrinsics_from(info);
  c.camera.width = int(img.width);
  c.camera.height = int(img.height);
  const bool distorted =
      std::any_of(info.D.begin(), info.D.end(), [](double d) { return d != 0.0; });
  if (!distorted) return c;
  std::ostringstream d;
  for (size_t i = 0; i < info.D.size(); ++i) d << (i ? ", " : "") << info.D[i];
  const std::string what = "camera_info on " + where + ": the camera is distorted (model '" +
                           info.distortion_model + "', D = [" + d.str() + "])";
  if (!allow_rectify) throw BagExtractError(what + " and --no-rectify refuses distorted cameras");
  cv::Mat K(3, 3, CV_64F, const_cast<double*>(info.K.data()));
  cv::Mat D(1, int(info.D.size()), CV_64F, const_cast<double*>(info.D.data()));
  cv::Mat R = cv::Mat::eye(3, 3, CV_64F);
  if (std::any_of(info.R.begin(), info.R.end(), [](double r) { return r != 0.0; }))
    R = cv::Mat(3, 3, CV_64F, const_cast<double*>(info.R.data())).clone();
  const core::PinholeIntrinsics& k = c.camera;
  const cv::Mat P = (cv::Mat_<double>(3, 3) << k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
  const cv::Size size(k.width, k.height);
  const std::string& m = info.distortion_model;
  if ((m == "plumb_bob" || m == "rational_polynomial") &&
      (info.D.size() == 4 || info.D.size() == 5 || info.D.size() == 8 || info.D.size() == 12 ||
       info.D.size() == 14)) {
    cv::initUndistortRectifyMap(K, D, R, P, size, CV_32FC1, c.map1, c.map2);
  } else if (m == "equidistant" && info.D.size() == 4) {
    cv::fisheye::initUndistortRectifyMap(K, D, R, P, size, CV_32FC1, c.map1, c.map2);
  } else {
    throw BagExtractError(what +
                          " and this model cannot be rectified here (plumb_bob and "
                          "rational_polynomial with 4, 5, 8, 12 or 14 coefficients, equidistant "
                          "with 4)");
  }
  return c;
}

}  // namespace ros_layer
}  // namespace rcvc_depth
