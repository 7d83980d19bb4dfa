#include "rcvc_depth/core/kitti/calibration.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {
namespace kitti {

torch::Tensor read_normalised_intrinsics(const std::string& calib_file, char side) {
  const std::string cam = side == 'r' ? "03" : "02";
  const std::vector<double> P = calib_values(calib_file, "P_rect_" + cam);
  const std::vector<double> S = calib_values(calib_file, "S_rect_" + cam);
  if (P.size() != 12 || S.size() != 2 || S[0] <= 0 || S[1] <= 0) {
    throw std::runtime_error(calib_file + ": no valid P_rect_" + cam + " / S_rect_" + cam);
  }
  torch::Tensor K = torch::eye(4);
  K[0][0] = P[0] / S[0];
  K[0][2] = P[2] / S[0];
  K[1][1] = P[5] / S[1];
  K[1][2] = P[6] / S[1];
  return K;
}

torch::Tensor read_odometry_intrinsics(const std::string& calib_file, int width, int height) {
  const std::vector<double> P = calib_values(calib_file, "P0");
  if (P.size() != 12 || width <= 0 || height <= 0 || !(P[0] > 0) || !(P[5] > 0)) {
    throw std::runtime_error(calib_file + ": no valid P0 (12 numbers) for a " +
                             std::to_string(width) + "x" + std::to_string(height) + " image");
  }
  torch::Tensor K = torch::eye(4);
  K[0][0] = P[0] / width;
  K[0][2] = P[2] / width;
  K[1][1] = P[5] / height;
  K[1][2] = P[6] / height;
  return K;
}

std::vector<torch::Tensor> read_poses(const std::string& path) {
  std::vector<torch::Tensor> out;
  for_each_line(
      path, "poses file (known poses need it)",
      [&](std::istringstream& is, const std::string&, int n) {
        torch::Tensor T = torch::eye(4, torch::kFloat64);
        auto a = T.accessor<double, 2>();
        for (int r = 0; r < 3; ++r) {
          for (int c = 0; c < 4; ++c) {
            if (!(is >> a[r][c]) || !std::isfinite(a[r][c])) {
              throw std::runtime_error(path + ":" + std::to_string(n) +
                                       ": expected 12 finite numbers (a 3x4 camera-to-world pose)");
            }
          }
        }
        out.push_back(T);
      });
  if (out.empty()) throw std::runtime_error(path + ": poses file lists no pose");
  return out;
}

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
