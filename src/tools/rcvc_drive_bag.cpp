// rcvc_drive_bag: a recorded drive (kitti::read_drive: the KITTI raw layout or an odometry
// sequence, e.g. ../shared/data/real/kitti_odometry_clip1) written as a rosbag that plays
// like the car: rgb8 images (gray replicated) and camera_info with the same stamps at the
// drive's rate, and /tf odom -> base_link -> camera_optical_frame from its poses.txt (REP
// 103: odom z up, its origin at the first camera). The same writer as rcvc_synth --bag.
#include <Eigen/Geometry>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/kitti/drive.h"
#include "rcvc_depth/ros/synth_bag_writer.h"
#include "rcvc_depth/tools/cli.h"

namespace core = rcvc_depth::core;
namespace cli = rcvc_depth::cli;

namespace {

// The camera's optical axes in a REP 103 body frame (x forward, y left, z up):
// forward = z_optical, left = -x_optical, up = -y_optical.
Eigen::Isometry3d body_from_optical() {
  Eigen::Matrix3d R;
  R << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R;
  return T;
}

}  // namespace

int main(int argc, char** argv) {
  std::string drive, out;
  double rate = 10.0;
  cli::Parser p("rcvc_drive_bag", "--drive DIR --out FILE.bag [--rate HZ]",
                "A recorded drive as a rosbag: images, camera_info and /tf from its poses.");
  p.text("drive", &drive, "drive folder: KITTI raw layout or odometry sequence [required]", "DIR")
      .text("out", &out, "the bag to write (atomically) [required]", "FILE")
      .number("rate", &rate, "frames per second of the recording (KITTI: 10)", "HZ");
  try {
    if (!p.parse_or_throw(argc, argv)) return 0;
    if (drive.empty() || out.empty() || !(rate > 0))
      throw std::invalid_argument("need --drive, --out and a rate > 0");
  } catch (const std::exception& e) {
    return p.usage_error(e.what());
  }
  try {
    const core::kitti::DriveFrames d = core::kitti::read_drive(drive);
    // odom: the first camera's position, z up; base_link: the camera's position, x forward.
    const Eigen::Isometry3d T_base_cam = body_from_optical();
    const Eigen::Isometry3d T_odom_world = body_from_optical();  // the world: camera 0's optical frame
    rcvc_depth::ros_layer::SynthBagWriter bag(out, d.K, T_base_cam);
    for (size_t i = 0; i < d.images.size(); ++i) {
      const cv::Mat bgr = cv::imread(d.images[i], cv::IMREAD_COLOR);
      if (bgr.empty()) throw std::runtime_error(d.images[i] + ": cannot read image");
      if (bgr.size() != cv::Size(d.K.width, d.K.height))
        throw std::runtime_error(d.images[i] + ": another size than the drive's first image");
      cv::Mat rgb;
      cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
      const Eigen::Isometry3d T_odom_cam = T_odom_world * core::isometry(d.poses[i]);
      bag.add(double(i) / rate, T_odom_cam * T_base_cam.inverse(), rgb);
    }
    bag.close();
    std::printf("rcvc_drive_bag: %zu frames of %s (%dx%d, fx %.2f) -> %s\n", d.images.size(),
                drive.c_str(), d.K.width, d.K.height, d.K.fx, out.c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_drive_bag: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
