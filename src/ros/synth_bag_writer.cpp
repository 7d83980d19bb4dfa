#include "rcvc_depth/ros/synth_bag_writer.h"

#include <geometry_msgs/TransformStamped.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>
#include <tf2_msgs/TFMessage.h>

#include <cstdio>
#include <cstring>
#include <stdexcept>

namespace rcvc_depth {
namespace ros_layer {

geometry_msgs::TransformStamped transform_msg(const Eigen::Isometry3d& T, const ros::Time& stamp,
                                              const std::string& parent, const std::string& child) {
  geometry_msgs::TransformStamped m;
  m.header.stamp = stamp;
  m.header.frame_id = parent;
  m.child_frame_id = child;
  m.transform.translation.x = T.translation().x();
  m.transform.translation.y = T.translation().y();
  m.transform.translation.z = T.translation().z();
  const Eigen::Quaterniond q(T.rotation());
  m.transform.rotation.x = q.x();
  m.transform.rotation.y = q.y();
  m.transform.rotation.z = q.z();
  m.transform.rotation.w = q.w();
  return m;
}

SynthBagWriter::SynthBagWriter(const std::string& path, const core::PinholeIntrinsics& camera,
                               const Eigen::Isometry3d& T_base_cam, SynthBagTopics topics)
    : path_(path),
      tmp_(path + ".tmp"),
      camera_(camera),
      T_base_cam_(T_base_cam),
      topics_(std::move(topics)) {
  bag_.open(tmp_, rosbag::bagmode::Write);
  open_ = true;
}

SynthBagWriter::~SynthBagWriter() {
  if (open_) {  // not closed: an error happened, leave no partial bag behind
    bag_.close();
    std::remove(tmp_.c_str());
  }
}

void SynthBagWriter::add(double time, const Eigen::Isometry3d& T_odom_base,
                         const core::synth::RenderedFrame& frame) {
  add(time, T_odom_base, frame.rgb);
}

void SynthBagWriter::add(double time, const Eigen::Isometry3d& T_odom_base, const cv::Mat& rgb) {
  if (rgb.type() != CV_8UC3) throw std::invalid_argument("SynthBagWriter::add: need 8-bit RGB");
  const ros::Time stamp(kSynthBagEpoch + time);
  sensor_msgs::Image img;
  img.header.stamp = stamp;
  img.header.frame_id = topics_.camera_frame;
  img.height = rgb.rows;
  img.width = rgb.cols;
  img.encoding = sensor_msgs::image_encodings::RGB8;
  img.is_bigendian = 0;
  img.step = img.width * 3;
  img.data.resize(size_t(img.step) * img.height);
  for (int v = 0; v < rgb.rows; ++v) {
    std::memcpy(&img.data[size_t(v) * img.step], rgb.ptr(v), img.step);
  }

  sensor_msgs::CameraInfo info;
  info.header = img.header;
  info.height = img.height;
  info.width = img.width;
  info.distortion_model = "plumb_bob";
  info.D.assign(5, 0.0);
  info.K = {camera_.fx, 0, camera_.cx, 0, camera_.fy, camera_.cy, 0, 0, 1};
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  info.P = {camera_.fx, 0, camera_.cx, 0, 0, camera_.fy, camera_.cy, 0, 0, 0, 1, 0};

  tf2_msgs::TFMessage tf;
  tf.transforms.push_back(transform_msg(T_odom_base, stamp, topics_.odom_frame, topics_.base_frame));
  tf.transforms.push_back(transform_msg(T_base_cam_, stamp, topics_.base_frame, topics_.camera_frame));

  bag_.write(topics_.tf, stamp, tf);
  bag_.write(topics_.image, stamp, img);
  bag_.write(topics_.camera_info, stamp, info);
}

void SynthBagWriter::close() {
  if (!open_) return;
  bag_.close();
  open_ = false;
  if (std::rename(tmp_.c_str(), path_.c_str()) != 0) {
    throw rosbag::BagException("cannot rename " + tmp_ + " to " + path_);
  }
}

}  // namespace ros_layer
}  // namespace rcvc_depth
