// Writes synthetic drives in the KITTI raw layout (plus KITTI-style depth ground
// truth, poses and moving-object masks), so one dataset reader serves both:
//
//   <root>/<date>/calib_cam_to_cam.txt
//   <root>/<date>/<date>_drive_<NNNN>_sync/image_02/data/%010d.png        RGB
//   <root>/<date>/<date>_drive_<NNNN>_sync/image_02/timestamps.txt
//   <root>/<date>/<date>_drive_<NNNN>_sync/proj_depth/groundtruth/image_02/%010d.png
//                                 uint16, metres x 256, 0 = no value (KITTI depth)
//   <root>/<date>/<date>_drive_<NNNN>_sync/motion_mask/image_02/%010d.png  0 / 255
//   <root>/<date>/<date>_drive_<NNNN>_sync/poses.txt   camera-to-world 3x4 per line
//   <root>/splits/<name>/{train,test}_files.txt   "<date>/<drive> <frame> l [motion|static]"
// The layout's files themselves: kitti/files.h.
#pragma once

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/core/synth/renderer.h"

namespace rcvc_depth {
namespace core {
namespace synth {

// A test frame counts as `motion` when at least this share of its pixels shows a
// moving object.
constexpr double kMotionPixelFraction = 0.005;

class KittiDriveWriter {
 public:
  KittiDriveWriter(const std::string& root, const std::string& date, int drive_number,
                   const PinholeIntrinsics& camera);

  // Frame `index` at `time` seconds, with its camera-to-world pose.
  void add(int index, double time, const Eigen::Isometry3d& T_world_cam,
           const RenderedFrame& frame);
  // Writes timestamps, poses and the calibration; returns what the splits need.
  kitti::DriveRecord finish();

 private:
  std::string root_, date_, drive_dir_;
  PinholeIntrinsics camera_;
  kitti::DriveRecord record_;
  std::vector<std::string> stamps_, poses_;
};

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
