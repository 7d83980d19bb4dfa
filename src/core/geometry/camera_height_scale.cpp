#include "rcvc_depth/core/geometry/camera_height_scale.h"

#include <pcl/ModelCoefficients.h>
#include <pcl/PointIndices.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/sample_consensus/method_types.h>
#include <pcl/sample_consensus/model_types.h>
#include <pcl/segmentation/sac_segmentation.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/core.hpp>
#include <vector>

namespace rcvc_depth {
namespace core {

namespace {

constexpr double kPi = 3.14159265358979323846;

struct Ransac {
  bool ok = false;
  Eigen::Vector4d plane;
  std::vector<int> inliers;
};

// PCL RANSAC for a plane whose normal is within max_tilt of the camera y axis.
Ransac fit(const pcl::PointCloud<pcl::PointXYZ>::Ptr& cloud, double threshold,
           const GroundPlaneConfig& c) {
  pcl::SACSegmentation<pcl::PointXYZ> seg;  // fixed seed: same input, same plane
  seg.setModelType(pcl::SACMODEL_PERPENDICULAR_PLANE);
  seg.setMethodType(pcl::SAC_RANSAC);
  seg.setAxis(Eigen::Vector3f(0.0f, 1.0f, 0.0f));
  seg.setEpsAngle(c.max_tilt_deg * kPi / 180.0);
  seg.setDistanceThreshold(threshold);
  seg.setMaxIterations(c.max_iterations);
  seg.setOptimizeCoefficients(true);
  seg.setInputCloud(cloud);
  pcl::PointIndices inliers;
  pcl::ModelCoefficients coeffs;
  seg.segment(inliers, coeffs);
  Ransac r;
  if (coeffs.values.size() != 4 || inliers.indices.empty()) return r;
  Eigen::Vector4d p(coeffs.values[0], coeffs.values[1], coeffs.values[2], coeffs.values[3]);
  const double n = p.head<3>().norm();
  if (!(n > 0.0)) return r;
  p /= n;
  if (p[1] < 0.0) p = -p;  // normal points down (+y), towards the road
  r.ok = true;
  r.plane = p;
  r.inliers = std::move(inliers.indices);
  return r;
}

}  // namespace

GroundFit fit_ground_plane(const cv::Mat& depth, const PinholeIntrinsics& K,
                           const GroundPlaneConfig& c) {
  GroundFit g;
  if (depth.type() != CV_32FC1 || depth.empty() || !K.valid()) {
    g.reason = "no depth image or intrinsics";
    return g;
  }
  const int stride = std::max(1, c.stride);
  const int v0 = std::clamp(static_cast<int>(std::ceil(c.roi_top * depth.rows)), 0, depth.rows);
  auto cloud = pcl::PointCloud<pcl::PointXYZ>::Ptr(new pcl::PointCloud<pcl::PointXYZ>);
  std::vector<float> zs;
  for (int v = v0; v < depth.rows; v += stride) {
    const float* row = depth.ptr<float>(v);
    for (int u = 0; u < depth.cols; u += stride) {
      const float z = row[u];
      if (!std::isfinite(z) || z <= 0.0f) continue;
      cloud->push_back(pcl::PointXYZ(static_cast<float>((u - K.cx) / K.fx * z),
                                     static_cast<float>((v - K.cy) / K.fy * z), z));
    }
  }
  if (static_cast<int>(cloud->size()) > c.max_points) {  // even thinning, deterministic
    auto thin = pcl::PointCloud<pcl::PointXYZ>::Ptr(new pcl::PointCloud<pcl::PointXYZ>);
    const double step = static_cast<double>(cloud->size()) / c.max_points;
    for (int i = 0; i < c.max_points; ++i) thin->push_back((*cloud)[static_cast<size_t>(i * step)]);
    cloud = thin;
  }
  g.points = static_cast<int>(cloud->size());
  if (g.points < c.min_inliers) {
    g.reason = "too few depth points below the horizon (" + std::to_string(g.points) + ")";
    return g;
  }
  for (const auto& p : *cloud) zs.push_back(p.z);
  std::nth_element(zs.begin(), zs.begin() + zs.size() / 2, zs.end());
  const double median_z = zs[zs.size() / 2];

  // Thresholds are relative (the depth's unit is unknown): coarse pass relative to the
  // depth, fine pass relative to the coarse height, so curbs and sidewalks drop out.
  Ransac coarse = fit(cloud, c.coarse_threshold * median_z, c);
  if (!coarse.ok) {
    g.reason = "no plane within " + std::to_string(c.max_tilt_deg) + " deg of level";
    return g;
  }
  const double h0 = std::abs(coarse.plane[3]);
  Ransac fine = fit(cloud, std::max(c.fine_threshold * h0, 1e-9), c);
  const Ransac& best = fine.ok ? fine : coarse;
  g.plane = best.plane;
  g.inliers = static_cast<int>(best.inliers.size());
  g.height = std::abs(best.plane[3]);
  g.tilt_deg = std::acos(std::clamp(best.plane[1], -1.0, 1.0)) * 180.0 / kPi;
  // The camera is above the plane: the origin lies on the side opposite the normal,
  // i.e. n . 0 + d < 0 with n pointing down.
  if (best.plane[3] >= 0.0) {
    g.reason = "plane is above the camera";
  } else if (g.inliers < c.min_inliers || g.inliers < c.min_inlier_ratio * g.points) {
    g.reason = "ground plane supported by " + std::to_string(g.inliers) + " of " +
               std::to_string(g.points) + " points";
  } else if (g.tilt_deg > c.max_tilt_deg) {
    g.reason = "plane tilted " + std::to_string(g.tilt_deg) + " deg";
  } else if (!(g.height > 0.0) || !std::isfinite(g.height)) {
    g.reason = "degenerate plane";
  } else {
    g.valid = true;
  }
  return g;
}

CameraHeightScale::CameraHeightScale(GroundPlaneConfig config) : config_(config) {}

double ground_texture(const cv::Mat& image, double roi_top) {
  if (image.empty()) return 0.0;
  const int top =
      std::clamp(static_cast<int>(std::lround(roi_top * image.rows)), 0, image.rows - 1);
  const cv::Mat region = image.rowRange(top, image.rows);
  cv::Scalar mean, stddev;
  cv::meanStdDev(region, mean, stddev);
  const double full = image.depth() == CV_8U ? 255.0 : image.depth() == CV_16U ? 65535.0 : 1.0;
  double spread = 0.0;
  for (int c = 0; c < std::min(region.channels(), 4); ++c) spread = std::max(spread, stddev[c]);
  return spread / full;
}

GroundFit CameraHeightScale::update(const cv::Mat& depth, const PinholeIntrinsics& K,
                                    const cv::Mat& image) {
  GroundFit g;
  const double texture =
      image.empty() || config_.min_texture <= 0.0 ? 1.0 : ground_texture(image, config_.roi_top);
  if (texture < config_.min_texture) {
    char why[200];
    std::snprintf(why, sizeof why,
                  "the image's ground region has no texture (brightness spread %.4f of full "
                  "scale, below %.4f): its depth is the network's prior, not a measurement",
                  texture, config_.min_texture);
    g.reason = why;
  } else {
    g = fit_ground_plane(depth, K, config_);
  }
  if (!g.valid) {
    ++rejected_fits_;
    return g;
  }
  ++valid_fits_;
  last_raw_ = config_.camera_height / g.height;
  window_.push_back(g.height);
  while (static_cast<int>(window_.size()) > std::max(1, config_.window)) window_.pop_front();
  return g;
}

double CameraHeightScale::scale() const {
  if (window_.empty()) return 1.0;
  // camera_height over the window's median fitted height: a new camera_height applies to
  // every fit in the window at once. (The lower median of the heights is the upper median
  // of camera_height / height, the same number as when the window held those scales.)
  std::vector<double> h(window_.begin(), window_.end());
  const size_t k = (h.size() - 1) / 2;
  std::nth_element(h.begin(), h.begin() + static_cast<std::ptrdiff_t>(k), h.end());
  return config_.camera_height / h[k];
}

void CameraHeightScale::reset() {
  window_.clear();
  last_raw_ = 1.0;
  valid_fits_ = rejected_fits_ = 0;
}

}  // namespace core
}  // namespace rcvc_depth
