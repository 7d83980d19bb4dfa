// Writes a synthetic drive as a rosbag that plays like a real car: rgb8 images and
// camera_info with identical stamps, and /tf odom -> base_link -> camera optical frame.
#pragma once

#include <geometry_msgs/TransformStamped.h>
#include <rosbag/bag.h>

#include <Eigen/Geometry>
#include <string>

#include "rcvc_depth/core/synth/renderer.h"

namespace rcvc_depth {
namespace ros_layer {

struct SynthBagTopics {
  std::string image = "/camera/image_raw";
  std::string camera_info = "/camera/camera_info";
  std::string tf = "/tf";
  std::string odom_frame = "odom";
  std::string base_frame = "base_link";
  std::string camera_frame = "camera_optical_frame";
};

// A TF message for T (parent <- child: p_parent = T p_child).
geometry_msgs::TransformStamped transform_msg(const Eigen::Isometry3d& T, const ros::Time& stamp,
                                              const std::string& parent, const std::string& child);

// Bag stamps start here (seconds since the epoch) so they are valid ROS times.
constexpr double kSynthBagEpoch = 1700000000.0;

class SynthBagWriter {
 public:
  // Writes to `path` + ".tmp"; close() renames it to `path`.
  SynthBagWriter(const std::string& path, const core::PinholeIntrinsics& camera,
                 const Eigen::Isometry3d& T_base_cam, SynthBagTopics topics = {});
  ~SynthBagWriter();

  void add(double time, const Eigen::Isometry3d& T_odom_base,
           const core::synth::RenderedFrame& frame);
  // Any 8-bit RGB image (a recorded drive's frame: rcvc_drive_bag).
  void add(double time, const Eigen::Isometry3d& T_odom_base, const cv::Mat& rgb);
  void close();

 private:
  std::string path_, tmp_;
  core::PinholeIntrinsics camera_;
  Eigen::Isometry3d T_base_cam_;
  SynthBagTopics topics_;
  rosbag::Bag bag_;
  bool open_ = false;
};

}  // namespace ros_layer
}  // namespace rcvc_depth
