// One recorded drive, whichever KITTI layout holds it: the raw layout (<date>/<drive>/
// image_02/data/, ../calib_cam_to_cam.txt, poses.txt, proj_depth/groundtruth/image_02/ where
// the drive has true depth) or an odometry sequence (image_0/, calib.txt's P0, poses.txt).
// What rcvc_map and rcvc_adapt read a drive with. No LibTorch in this header.
#pragma once

#include <Eigen/Geometry>
#include <array>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/pinhole.h"

namespace rcvc_depth {
namespace core {

// A camera-to-world rigid transform (row-major 3x4, a KITTI poses.txt line).
using Pose34 = std::array<double, 12>;

inline Eigen::Isometry3d isometry(const Pose34& p) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) m(r, c) = p[size_t(4 * r + c)];
  return Eigen::Isometry3d(m);
}

inline Pose34 pose34(const Eigen::Isometry3d& T) {
  Pose34 p;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) p[size_t(4 * r + c)] = T.matrix()(r, c);
  return p;
}

namespace kitti {

struct DriveFrames {
  std::string folder;
  std::vector<std::string> images;
  std::vector<std::string> truth;  // one per image where the drive has true depth, else empty
  std::vector<Pose34> poses;       // camera-to-world, one per image; empty without poses.txt
  PinholeIntrinsics K;             // of the images (the first image's size)
};

// `calib`: the raw layout's calib_cam_to_cam.txt (empty: <folder>/../calib_cam_to_cam.txt).
// With `need_poses`, a missing poses.txt or fewer poses than images is an error. Throws
// std::runtime_error naming what is missing (no images, no calibration, no poses).
DriveFrames read_drive(const std::string& folder, bool need_poses = true,
                       const std::string& calib = "");

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
