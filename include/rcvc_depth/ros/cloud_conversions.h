// Organized XYZ grids (core::backproject) -> sensor_msgs/PointCloud2 through PCL and
// pcl_conversions: organized with NaN for invalid points (is_dense = false), optional
// packed rgb, optional rigid transform and optional voxel-grid downsampling.
#pragma once

#include <sensor_msgs/PointCloud2.h>
#include <std_msgs/Header.h>

#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <optional>

namespace rcvc_depth {
namespace ros_layer {

struct CloudOptions {
  double voxel_leaf = 0.0;  // > 0: pcl::VoxelGrid with this leaf (metres); unorganized then
  // Applied to every point (camera optical frame -> header.frame_id of the output).
  std::optional<Eigen::Isometry3d> transform;
};

// xyz: CV_32FC3 grid; bgr: empty, or CV_8UC3 of the same size (adds packed rgb).
// The message's header is `header` (set its frame_id to the transform's target).
sensor_msgs::PointCloud2Ptr make_cloud(const std_msgs::Header& header, const cv::Mat& xyz,
                                       const cv::Mat& bgr, const CloudOptions& options);

}  // namespace ros_layer
}  // namespace rcvc_depth
