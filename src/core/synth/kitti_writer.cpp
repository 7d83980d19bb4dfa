#include "rcvc_depth/core/synth/kitti_writer.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

namespace rcvc_depth {
namespace core {
namespace synth {

namespace fs = std::filesystem;

namespace {

std::string tmp_name(const std::string& path, const std::string& ext) {
  return path + ".tmp" + std::to_string(::getpid()) + ext;
}

}  // namespace

void write_png_atomic(const std::string& path, const cv::Mat& image) {
  const std::string tmp = tmp_name(path, ".png");  // imwrite picks the codec by extension
  if (!cv::imwrite(tmp, image)) throw std::runtime_error("cannot write " + path);
  fs::rename(tmp, path);
}

void write_text_atomic(const std::string& path, const std::string& text) {
  const std::string tmp = tmp_name(path, "");
  {
    std::ofstream out(tmp, std::ios::binary);
    out << text;
    if (!out) throw std::runtime_error("cannot write " + path);
  }
  fs::rename(tmp, path);
}

std::string kitti_frame_name(int index) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%010d.png", index);
  return buf;
}

std::string kitti_drive_folder(const std::string& date, int drive_number) {
  char drive[64];
  std::snprintf(drive, sizeof(drive), "%s_drive_%04d_sync", date.c_str(), drive_number);
  return date + "/" + drive;
}

std::string kitti_pose_line(const Eigen::Isometry3d& T_world_cam) {
  std::ostringstream pose;
  pose.precision(9);
  pose << std::scientific;
  const Eigen::Matrix<double, 3, 4> M = T_world_cam.matrix().topRows<3>();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) pose << (r || c ? " " : "") << M(r, c);
  }
  return pose.str();
}

std::string kitti_timestamp(const std::string& date, double seconds_of_day) {
  const double sec = seconds_of_day;
  const int h = int(sec / 3600), m = int(std::fmod(sec, 3600.0) / 60);
  char stamp[64];
  std::snprintf(stamp, sizeof(stamp), "%s %02d:%02d:%012.9f", date.c_str(), h, m,
                std::fmod(sec, 60.0));
  std::string s = stamp;
  for (char& ch : s) ch = ch == '_' ? '-' : ch;
  return s;
}

std::string kitti_calib_text(const std::string& date, const PinholeIntrinsics& c,
                             const std::string& note) {
  std::ostringstream calib;
  calib.precision(9);
  calib << std::scientific;
  calib << "calib_time: " << date << " " << note << "\n"
        << "corner_dist: 0.000000e+00\n"
        << "S_02: " << double(c.width) << " " << double(c.height) << "\n"
        << "K_02: " << c.fx << " 0 " << c.cx << " 0 " << c.fy << " " << c.cy << " 0 0 1\n"
        << "D_02: 0 0 0 0 0\n"
        << "R_02: 1 0 0 0 1 0 0 0 1\n"
        << "T_02: 0 0 0\n"
        << "S_rect_02: " << double(c.width) << " " << double(c.height) << "\n"
        << "R_rect_02: 1 0 0 0 1 0 0 0 1\n"
        << "P_rect_02: " << c.fx << " 0 " << c.cx << " 0 0 " << c.fy << " " << c.cy
        << " 0 0 0 1 0\n";
  return calib.str();
}

cv::Mat depth_to_kitti_png(const cv::Mat& depth) {
  cv::Mat png(depth.size(), CV_16UC1);
  for (int v = 0; v < depth.rows; ++v) {
    const float* d = depth.ptr<float>(v);
    uint16_t* p = png.ptr<uint16_t>(v);
    for (int u = 0; u < depth.cols; ++u) {
      const double x = std::round(double(d[u]) * 256.0);
      p[u] = (d[u] > 0 && x >= 1 && x <= 65535) ? static_cast<uint16_t>(x) : 0;
    }
  }
  return png;
}

cv::Mat kitti_png_to_depth(const cv::Mat& png) {
  cv::Mat depth;
  png.convertTo(depth, CV_32FC1, 1.0 / 256.0);
  return depth;
}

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

void write_splits(const std::string& root, const std::string& name,
                  const std::vector<DriveRecord>& train, const std::vector<DriveRecord>& test,
                  int test_stride) {
  const fs::path dir = fs::path(root) / "splits" / name;
  fs::create_directories(dir);
  std::ostringstream tr, te;
  for (const auto& r : train) {
    for (size_t i = 1; i + 1 < r.motion.size(); ++i) tr << r.folder << " " << i << " l\n";
  }
  for (const auto& r : test) {
    for (size_t i = 1; i + 1 < r.motion.size(); i += test_stride) {
      te << r.folder << " " << i << " l " << (r.motion[i] ? "motion" : "static") << "\n";
    }
  }
  write_text_atomic((dir / "train_files.txt").string(), tr.str());
  write_text_atomic((dir / "test_files.txt").string(), te.str());
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
