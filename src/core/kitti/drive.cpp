// read_drive: a drive's images, intrinsics, poses and true depth, raw or odometry layout.
#include "rcvc_depth/core/kitti/drive.h"

#include <algorithm>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

#include "rcvc_depth/core/kitti/calibration.h"

namespace rcvc_depth {
namespace core {
namespace kitti {

namespace fs = std::filesystem;

namespace {

std::vector<std::string> pngs(const fs::path& dir) {
  std::vector<std::string> out;
  if (!fs::is_directory(dir)) return out;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() == ".png") out.push_back(e.path().string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace

DriveFrames read_drive(const std::string& folder, bool need_poses, const std::string& calib) {
  DriveFrames d;
  d.folder = folder;
  const fs::path root(folder);
  const bool raw = fs::is_directory(root / "image_02" / "data");
  d.images = pngs(raw ? root / "image_02" / "data" : root / "image_0");
  if (d.images.empty()) {
    throw std::runtime_error(folder + ": no images (image_02/data/*.png of the KITTI raw layout "
                             "or image_0/*.png of an odometry sequence)");
  }
  const cv::Mat first = cv::imread(d.images[0], cv::IMREAD_UNCHANGED);
  if (first.empty()) throw std::runtime_error(d.images[0] + ": cannot read image");
  const torch::Tensor Kn =
      raw ? read_normalised_intrinsics(
                calib.empty() ? (root.parent_path() / "calib_cam_to_cam.txt").string() : calib)
          : read_odometry_intrinsics((root / "calib.txt").string(), first.cols, first.rows);
  d.K = {first.cols, first.rows, Kn[0][0].item<double>() * first.cols,
         Kn[1][1].item<double>() * first.rows, Kn[0][2].item<double>() * first.cols,
         Kn[1][2].item<double>() * first.rows};
  if (raw) {
    const std::vector<std::string> truth = pngs(root / "proj_depth" / "groundtruth" / "image_02");
    if (truth.size() == d.images.size()) d.truth = truth;
  }
  if (!need_poses && !fs::exists(root / "poses.txt")) return d;
  const std::vector<torch::Tensor> poses = read_poses((root / "poses.txt").string());
  if (poses.size() < d.images.size()) {
    throw std::runtime_error(folder + "/poses.txt: " + std::to_string(poses.size()) +
                             " poses for " + std::to_string(d.images.size()) + " images");
  }
  for (size_t i = 0; i < d.images.size(); ++i) {
    auto a = poses[i].accessor<double, 2>();
    Pose34 p;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) p[size_t(4 * r + c)] = a[r][c];
    }
    d.poses.push_back(p);
  }
  return d;
}

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
