// Metric scale from the camera height: fit the road plane (PCL RANSAC) to the lower part
// of a depth image, scale = known camera height / fitted height, smoothed over frames.
// A mono-trained network is right only up to scale; a camera at a known height over a
// flat road fixes it. No ROS: depth images and intrinsics in, numbers out.
#pragma once

#include <Eigen/Core>
#include <deque>
#include <opencv2/core.hpp>
#include <string>

#include "rcvc_depth/core/geometry/depth_image.h"

namespace rcvc_depth {
namespace core {

struct GroundPlaneConfig {
  double camera_height = 1.65;     // metres from the optical centre down to the road
  double roi_top = 0.55;           // fit rows below this fraction of the image height
  int stride = 2;                  // sample every stride-th pixel of the region
  int max_points = 6000;           // cap on the sampled points (evenly thinned)
  double max_tilt_deg = 15.0;      // plane normal vs the camera's y axis (down)
  double coarse_threshold = 0.02;  // first RANSAC pass: inlier distance / median depth...
  double fine_threshold = 0.03;    // ...second pass: inlier distance / first-pass height
  int max_iterations = 300;
  double min_inlier_ratio = 0.25;  // of the sampled points, for a fit to count
  int min_inliers = 150;
  int window = 15;  // the smoothed scale is the median of the last `window` valid fits
  // With the camera image: a ground region whose brightness varies less than this (standard
  // deviation, share of the full scale: 0.01 = 2.55 of 255) has nothing a network can
  // measure (a lens cap, a blank or saturated frame), only its prior: no fit. 0: no check.
  double min_texture = 0.01;
};

struct GroundFit {
  bool valid = false;
  double height = 0.0;  // camera above the plane, in the depth image's units
  Eigen::Vector4d plane = Eigen::Vector4d::Zero();  // n . p + d = 0, |n| = 1, n_y > 0
  int points = 0;                                   // sampled points in the region
  int inliers = 0;
  double tilt_deg = 0.0;
  std::string reason;  // why the fit is invalid ("" when valid)
};

// The brightness spread of an image's ground region (rows below roi_top of its height): the
// largest per-channel standard deviation as a share of the full scale (255 for 8-bit, 65535
// for 16-bit, 1 for float images).
double ground_texture(const cv::Mat& image, double roi_top);

// One RANSAC fit on one depth image (NaN / 0 = no depth), K at the image's size.
GroundFit fit_ground_plane(const cv::Mat& depth, const PinholeIntrinsics& K,
                           const GroundPlaneConfig& config);

class CameraHeightScale {
 public:
  explicit CameraHeightScale(GroundPlaneConfig config = {});

  // Fits the ground on `depth` (any consistent unit) and, when the fit is valid, adds
  // camera_height / height to the window. Returns the fit. With the camera `image` the
  // depth was predicted from, a ground region without texture (min_texture) is no fit.
  GroundFit update(const cv::Mat& depth, const PinholeIntrinsics& K,
                   const cv::Mat& image = cv::Mat());

  bool has_scale() const { return !window_.empty(); }
  // camera_height / the median fitted height of the window (so a changed camera_height
  // applies at once); 1 before the first valid fit.
  double scale() const;
  double last_raw_scale() const { return last_raw_; }
  long valid_fits() const { return valid_fits_; }
  long rejected_fits() const { return rejected_fits_; }
  const GroundPlaneConfig& config() const { return config_; }
  void set_camera_height(double h) { config_.camera_height = h; }
  void reset();

 private:
  GroundPlaneConfig config_;
  std::deque<double> window_;  // fitted heights of the last `window` valid fits
  double last_raw_ = 1.0;
  long valid_fits_ = 0, rejected_fits_ = 0;
};

}  // namespace core
}  // namespace rcvc_depth
