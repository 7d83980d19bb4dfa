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
#pragma once

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "rcvc_depth/core/synth/renderer.h"

namespace rcvc_depth {
namespace core {
namespace synth {

// A test frame counts as `motion` when at least this share of its pixels shows a
// moving object.
constexpr double kMotionPixelFraction = 0.005;

struct DriveRecord {
  std::string folder;        // "<date>/<date>_drive_<NNNN>_sync"
  std::vector<bool> motion;  // per frame
};

class KittiDriveWriter {
 public:
  KittiDriveWriter(const std::string& root, const std::string& date, int drive_number,
                   const PinholeIntrinsics& camera);

  // Frame `index` at `time` seconds, with its camera-to-world pose.
  void add(int index, double time, const Eigen::Isometry3d& T_world_cam,
           const RenderedFrame& frame);
  // Writes timestamps, poses and the calibration; returns what the splits need.
  DriveRecord finish();

 private:
  std::string root_, date_, drive_dir_;
  PinholeIntrinsics camera_;
  DriveRecord record_;
  std::vector<std::string> stamps_, poses_;
};

// Writes a PNG through a temporary file and a rename (never a half-written file).
void write_png_atomic(const std::string& path, const cv::Mat& image);
// Writes text the same way.
void write_text_atomic(const std::string& path, const std::string& text);

// The text of the layout's files, shared with rcvc_bag_extract's writer:
// an image's file name, "%010d.png";
std::string kitti_frame_name(int index);
// a drive's folder, "<date>/<date>_drive_<NNNN>_sync";
std::string kitti_drive_folder(const std::string& date, int drive_number);
// one poses.txt line (the camera-to-world pose's top 3x4, row-major);
std::string kitti_pose_line(const Eigen::Isometry3d& T_world_cam);
// one timestamps.txt line, "YYYY-MM-DD HH:MM:SS.nnnnnnnnn", from a "YYYY_MM_DD" date and
// the seconds since that day's midnight;
std::string kitti_timestamp(const std::string& date, double seconds_of_day);
// calib_cam_to_cam.txt for one rectified camera as image_02 (`note` follows calib_time).
std::string kitti_calib_text(const std::string& date, const PinholeIntrinsics& camera,
                             const std::string& note);

// KITTI depth PNG: uint16 metres x 256, 0 where depth <= 0 or not representable.
cv::Mat depth_to_kitti_png(const cv::Mat& depth);
cv::Mat kitti_png_to_depth(const cv::Mat& png);

// Monodepth2-style split files. Training frames skip each drive's first and last
// frame (snippets need t-1 and t+1); every `test_stride`-th frame of a test drive
// is listed with its motion / static tag.
void write_splits(const std::string& root, const std::string& name,
                  const std::vector<DriveRecord>& train, const std::vector<DriveRecord>& test,
                  int test_stride = 2);

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
