// The KITTI layouts' files, read and written in one place (no LibTorch: ROS-only code
// includes this): the raw layout (<date>/calib_cam_to_cam.txt, <date>/<drive>/image_02/data/
// %010d.png, proj_depth/groundtruth/ uint16 PNGs of metres x 256, poses.txt, timestamps.txt,
// splits/<name>/{train,test}_files.txt of "<date>/<drive> <frame> l [motion|static]") and the
// odometry layout (calib.txt, image_0/%06d.png, poses.txt); atomic writes. Calibration and
// poses as tensors: kitti/calibration.h; LiDAR: kitti/lidar.h; synthetic drives:
// synth/drive_writer.h.
#pragma once

#include <Eigen/Geometry>
#include <functional>
#include <opencv2/core.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/pinhole.h"

namespace rcvc_depth {
namespace core {
namespace kitti {

struct DriveRecord {
  std::string folder;        // "<date>/<date>_drive_<NNNN>_sync"
  std::vector<bool> motion;  // per frame
};

struct SplitEntry {
  std::string folder;  // "<date>/<drive>" (odometry layout: ".")
  int frame = 0;
  char side = 'l';  // l: image_02, r: image_03
  std::string tag;  // optional 4th column, e.g. motion / static
  int source = 0;   // index into the dataset's sources
};

// Reads "<folder> <frame> <l|r> [tag]" lines; throws std::runtime_error naming the file
// and line when one is malformed.
std::vector<SplitEntry> read_split(const std::string& path);

// How a dataset folder is laid out.
enum class DataLayout {
  kRaw,       // KITTI raw: <date>/calib_cam_to_cam.txt, <date>/<drive>/image_02/data/
  kOdometry,  // KITTI odometry sequence: calib.txt (P0), image_0/%06d.png, poses.txt
};

// The layout of `root`. The KITTI object layout (calib/, image_2/, velodyne/: frames with
// LiDAR that score models) is refused with std::invalid_argument: evaluation only, never
// training. A folder of neither layout is a std::runtime_error naming what is missing.
DataLayout detect_layout(const std::string& root);

// Calls fn(line_stream, line, line_number) for every non-blank line of a text file;
// `what` names the file's kind in the error when it cannot be opened.
void for_each_line(const std::string& path, const std::string& what,
                   const std::function<void(std::istringstream&, const std::string&, int)>& fn);

// The numbers after "key:" on the first line of a calibration file that starts with it
// (calib_cam_to_cam.txt, calib_velo_to_cam.txt, an odometry calib.txt); empty when no line
// does. A file that cannot be opened is a std::runtime_error naming it.
std::vector<double> calib_values(const std::string& file, const std::string& key);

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

}  // namespace kitti
}  // namespace core
}  // namespace rcvc_depth
