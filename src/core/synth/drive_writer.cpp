#include "rcvc_depth/core/synth/drive_writer.h"

#include <filesystem>
#include <opencv2/imgproc.hpp>

namespace rcvc_depth {
namespace core {
namespace synth {

namespace fs = std::filesystem;
using namespace kitti;

KittiDriveWriter::KittiDriveWriter(const std::string& root, const std::string& date,
                                   int drive_number, const PinholeIntrinsics& camera)
    : root_(root), date_(date), camera_(camera) {
  record_.folder = kitti_drive_folder(date, drive_number);
  drive_dir_ = (fs::path(root) / record_.folder).string();
  for (const char* sub :
       {"image_02/data", "proj_depth/groundtruth/image_02", "motion_mask/image_02"}) {
    fs::create_directories(fs::path(drive_dir_) / sub);
  }
}

void KittiDriveWriter::add(int index, double time, const Eigen::Isometry3d& T_world_cam,
                           const RenderedFrame& frame) {
  const fs::path d(drive_dir_);
  cv::Mat bgr;
  cv::cvtColor(frame.rgb, bgr, cv::COLOR_RGB2BGR);
  write_png_atomic((d / "image_02/data" / kitti_frame_name(index)).string(), bgr);
  write_png_atomic((d / "proj_depth/groundtruth/image_02" / kitti_frame_name(index)).string(),
                   depth_to_kitti_png(frame.depth));
  write_png_atomic((d / "motion_mask/image_02" / kitti_frame_name(index)).string(), frame.moving);
  const double moving = cv::countNonZero(frame.moving) / double(frame.moving.total());
  if (static_cast<int>(record_.motion.size()) <= index) record_.motion.resize(index + 1, false);
  record_.motion[index] = moving >= kMotionPixelFraction;

  // KITTI timestamps: a fixed synthetic day.
  stamps_.push_back(kitti_timestamp(date_, 12 * 3600.0 + time));
  poses_.push_back(kitti_pose_line(T_world_cam));
}

DriveRecord KittiDriveWriter::finish() {
  const fs::path d(drive_dir_);
  std::string stamps, poses;
  for (const auto& s : stamps_) stamps += s + "\n";
  for (const auto& p : poses_) poses += p + "\n";
  write_text_atomic((d / "image_02/timestamps.txt").string(), stamps);
  write_text_atomic((d / "poses.txt").string(), poses);

  write_text_atomic((fs::path(root_) / date_ / "calib_cam_to_cam.txt").string(),
                    kitti_calib_text(date_, camera_, "synthetic"));
  return record_;
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
