#include "rcvc_depth/core/kitti/lidar.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {
namespace kitti {

VelodyneCalib read_kitti_object_calib(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open calibration");
  VelodyneCalib c;
  bool p2 = false, r0 = false, tr = false;
  std::string line;
  while (std::getline(in, line)) {
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    const std::string key = line.substr(0, colon);
    std::istringstream is(line.substr(colon + 1));
    std::vector<double> v;
    double x;
    while (is >> x) v.push_back(x);
    if (key == "P2" && v.size() == 12) {
      for (int k = 0; k < 12; ++k) c.P2(k / 4, k % 4) = v[k];
      p2 = true;
    } else if (key == "R0_rect" && v.size() == 9) {
      for (int k = 0; k < 9; ++k) c.R0(k / 3, k % 3) = v[k];
      r0 = true;
    } else if (key == "Tr_velo_to_cam" && v.size() == 12) {
      for (int k = 0; k < 12; ++k) c.velo_to_cam(k / 4, k % 4) = v[k];
      tr = true;
    }
  }
  if (!p2 || !r0 || !tr) throw std::runtime_error(path + ": needs P2, R0_rect and Tr_velo_to_cam");
  return c;
}

std::vector<Eigen::Vector4f> read_velodyne(const std::string& path) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) throw std::runtime_error(path + ": cannot open Velodyne scan");
  const std::streamsize bytes = in.tellg();
  if (bytes % 16 != 0) throw std::runtime_error(path + ": size is not a multiple of 16 bytes");
  std::vector<Eigen::Vector4f> pts(bytes / 16);
  in.seekg(0);
  in.read(reinterpret_cast<char*>(pts.data()), bytes);
  return pts;
}

cv::Mat velodyne_depth(const std::vector<Eigen::Vector4f>& scan, const VelodyneCalib& c, int width,
                       int height) {
  const Eigen::Matrix<double, 3, 4> P = c.P2 * c.R0 * c.velo_to_cam;
  cv::Mat depth(height, width, CV_32FC1, cv::Scalar(0));
  for (const auto& s : scan) {
    if (s.x() < 0) continue;  // behind the sensor (x points forward)
    const Eigen::Vector3d q = P * Eigen::Vector4d(s.x(), s.y(), s.z(), 1.0);
    if (q.z() <= 0) continue;
    // Monodepth2's generate_depth_map: round, then shift by one to zero-based pixels.
    const int u = int(std::lround(q.x() / q.z())) - 1, v = int(std::lround(q.y() / q.z())) - 1;
    if (u < 0 || v < 0 || u >= width || v >= height) continue;
    float& d = depth.at<float>(v, u);
    if (d == 0 || q.z() < d) d = float(q.z());  // the nearest return wins
  }
  return depth;
}

VelodyneCalib read_raw_velodyne_calib(const std::string& date_dir) {
  VelodyneCalib c;
  auto values = [](const std::string& file, const std::string& key) {
    std::vector<double> v = calib_values(file, key);
    if (v.empty()) throw std::runtime_error(file + ": no " + key);
    return v;
  };
  const auto R = values(date_dir + "/calib_velo_to_cam.txt", "R");
  const auto T = values(date_dir + "/calib_velo_to_cam.txt", "T");
  const auto R0 = values(date_dir + "/calib_cam_to_cam.txt", "R_rect_00");
  const auto P = values(date_dir + "/calib_cam_to_cam.txt", "P_rect_02");
  for (int k = 0; k < 9; ++k) {
    c.velo_to_cam(k / 3, k % 3) = R.at(k);
    c.R0(k / 3, k % 3) = R0.at(k);
  }
  for (int k = 0; k < 3; ++k) c.velo_to_cam(k, 3) = T.at(k);
  for (int k = 0; k < 12; ++k) c.P2(k / 4, k % 4) = P.at(k);
  return c;
}

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
