// The KITTI layouts' calibration and poses as tensors: a raw drive's calib_cam_to_cam.txt
// and an odometry sequence's calib.txt as normalised intrinsics (Monodepth2's convention),
// and poses.txt as camera-to-world matrices. LibTorch: kept out of kitti/files.h, which
// ROS-only code includes.
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {
namespace kitti {

// Intrinsics of a camera from calib_cam_to_cam.txt as a normalised 4x4 matrix (row 0
// divided by the image width, row 1 by the height), Monodepth2's convention.
torch::Tensor read_normalised_intrinsics(const std::string& calib_file, char side = 'l');

// Intrinsics of an odometry sequence from its calib.txt (P0) and image size, as a
// normalised 4x4 matrix like read_normalised_intrinsics'.
torch::Tensor read_odometry_intrinsics(const std::string& calib_file, int width, int height);

// Camera-to-world poses of a drive, one 4x4 (double) per frame, from "<drive>/poses.txt".
// Throws std::runtime_error naming the file and line when one is malformed.
std::vector<torch::Tensor> read_poses(const std::string& path);

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
