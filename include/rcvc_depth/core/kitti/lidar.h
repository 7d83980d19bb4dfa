// KITTI's LiDAR ground truth: a Velodyne scan (float32 x, y, z, reflectance), the
// calibration that takes it into the camera (a KITTI object frame's calib file, or a raw
// drive's calib_velo_to_cam.txt + calib_cam_to_cam.txt), and the sparse depth map it gives
// in image_2 (the nearest return per pixel), as the Eigen split's ground truth is made.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {
namespace kitti {

// KITTI object calibration (P2, R0_rect, Tr_velo_to_cam) and the sparse depth map of a
// Velodyne scan (float32 x, y, z, reflectance) in image_2: the nearest return per pixel.
struct VelodyneCalib {
  Eigen::Matrix<double, 3, 4> P2;
  Eigen::Matrix4d R0 = Eigen::Matrix4d::Identity();
  Eigen::Matrix4d velo_to_cam = Eigen::Matrix4d::Identity();
};
VelodyneCalib read_kitti_object_calib(const std::string& path);
std::vector<Eigen::Vector4f> read_velodyne(const std::string& path);
cv::Mat velodyne_depth(const std::vector<Eigen::Vector4f>& scan, const VelodyneCalib& calib,
                       int width, int height);

// A raw drive's calibration: calib_velo_to_cam.txt (R, T) and calib_cam_to_cam.txt
// (R_rect_00, P_rect_02) in the date folder.
VelodyneCalib read_raw_velodyne_calib(const std::string& date_dir);

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
