#include "rcvc_depth/core/kitti/files.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

namespace rcvc_depth {
namespace core {
namespace kitti {

namespace fs = std::filesystem;

namespace {

std::string tmp_name(const std::string& path, const std::string& ext) {
  return path + ".tmp" + std::to_string(::getpid()) + ext;
}

}  // namespace

void for_each_line(const std::string& path, const std::string& what,
                   const std::function<void(std::istringstream&, const std::string&, int)>& fn) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open " + what);
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    std::istringstream is(line);
    fn(is, line, n);
  }
}

std::vector<SplitEntry> read_split(const std::string& path) {
  std::vector<SplitEntry> out;
  for_each_line(path, "split file", [&](std::istringstream& is, const std::string& line, int n) {
    SplitEntry e;
    std::string side;
    if (!(is >> e.folder >> e.frame >> side) || (side != "l" && side != "r")) {
      throw std::runtime_error(path + ":" + std::to_string(n) +
                               ": expected '<folder> <frame> <l|r> [tag]', got '" + line + "'");
    }
    e.side = side[0];
    is >> e.tag;
    out.push_back(e);
  });
  if (out.empty()) throw std::runtime_error(path + ": split file lists no frames");
  return out;
}

DataLayout detect_layout(const std::string& root) {
  const fs::path r(root);
  if (fs::is_directory(r / "velodyne") && fs::is_directory(r / "image_2")) {
    throw std::invalid_argument(root +
                                ": the KITTI object layout (frames with LiDAR) is for "
                                "evaluation only, never for training");
  }
  if (fs::is_regular_file(r / "calib.txt") && fs::is_directory(r / "image_0"))
    return DataLayout::kOdometry;
  if (fs::is_directory(r)) return DataLayout::kRaw;
  throw std::runtime_error(root + ": no such dataset folder");
}

std::vector<double> calib_values(const std::string& file, const std::string& key) {
  std::vector<double> v;
  bool found = false;
  for_each_line(file, "calibration file", [&](std::istringstream&, const std::string& line, int) {
    if (found || line.rfind(key + ":", 0) != 0) return;
    std::istringstream is(line.substr(key.size() + 1));
    double x;
    while (is >> x) v.push_back(x);
    found = true;
  });
  return v;
}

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

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
