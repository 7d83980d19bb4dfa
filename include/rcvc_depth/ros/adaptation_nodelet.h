// rcvc_depth/AdaptationNodelet: the same image + camera_info as the depth nodelet in;
// every window of three accepted frames (t-1, t, t+1; a frame is accepted after
// `stride_frames` frames and `stride_metres` of travel) gives a rcvc_depth/Consistency
// message and optionally the per-pixel photometric error image. With fine_tune it also
// takes optimiser steps on its own copy of the networks, guarded against divergence, and
// hands the accepted weights to the depth nodelet of the same manager through the
// process-wide model registry. Windows arriving while one is being processed replace
// each other (the newest waits): the camera callback never blocks on the network.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <image_transport/image_transport.h>
#include <nodelet/nodelet.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <Eigen/Geometry>
#include <array>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "rcvc_depth/core/adapt/window_builder.h"
#include "rcvc_depth/core/infer/latest_worker.h"
#include "rcvc_depth/ros/log_throttle.h"

namespace rcvc_depth {
namespace ros_layer {

class AdaptationNodelet : public nodelet::Nodelet {
 public:
  ~AdaptationNodelet() override;

 private:
  // Three accepted frames (core/adapt/window_builder.h), each with its image message as
  // its source and its camera in odom_frame from TF as its pose.
  using Window = core::AdaptWindow;

  void onInit() override;
  void camera_cb(const sensor_msgs::ImageConstPtr& image,
                 const sensor_msgs::CameraInfoConstPtr& info);
  std::optional<Eigen::Isometry3d> lookup_pose(const std_msgs::Header& header);
  void process(const Window& window);
  bool save_cb(std_srvs::Trigger::Request& req, std_srvs::Trigger::Response& res);
  void reject(const std::string& what, const std_msgs::Header& header);
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat);

  // Parameters
  int num_threads_ = 1;
  bool use_tf_poses_ = false;
  std::string odom_frame_ = "odom";
  double tf_timeout_ = 0.05;
  int stride_frames_ = 1;
  double stride_metres_ = 0.0;
  bool publish_error_image_ = true;
  double warn_threshold_ = 0.2;
  int warn_windows_ = 5;
  bool save_on_shutdown_ = true;

  // ROS
  std::shared_ptr<image_transport::ImageTransport> it_;
  image_transport::CameraSubscriber sub_camera_;
  ros::Publisher pub_consistency_;
  image_transport::Publisher pub_error_;
  ros::ServiceServer save_srv_;
  std::unique_ptr<tf2_ros::Buffer> tf_buffer_;
  std::unique_ptr<tf2_ros::TransformListener> tf_listener_;
  std::unique_ptr<diagnostic_updater::Updater> updater_;
  ros::WallTimer diag_timer_;

  // Window assembly (camera callback)
  std::mutex frames_mutex_;
  core::WindowBuilder builder_;  // stride_frames, stride_metres, restarts

  // Worker
  std::unique_ptr<core::OnlineAdapter> adapter_;
  std::mutex adapter_mutex_;           // worker and the save service
  core::LatestWorker<Window> worker_;  // one window in the slot

  // Statistics, guarded by stats_mutex_
  std::mutex stats_mutex_;
  struct Stats {
    long frames = 0, accepted = 0, windows = 0, skipped = 0, rejected = 0, updates = 0,
         rollbacks = 0, no_tf = 0, bad_windows_in_row = 0;
    long posenet_fallback = 0;  // windows on PoseNet although use_tf_poses
    double last_total = 0, total_sum = 0, step_s_sum = 0;
    double drift = 0;  // the depth guard's drift at the kept weights
    long steps = 0;
    uint64_t weights_version = 0;
  } stats_;
  std::string last_error_, last_note_, last_checkpoint_, pose_source_;
  std::string last_fallback_;       // why the last PoseNet fallback happened
  LogThrottle log_throttle_;        // per-message, guarded by stats_mutex_
  long saved_at_step_ = 0;          // stats_mutex_ (the worker and the service write it)
  long rejected_at_last_diag_ = 0;  // WARN only while frames are being rejected
  long fallback_at_last_diag_ = 0;  // WARN only while windows fall back to PoseNet
};

}  // namespace ros_layer
}  // namespace rcvc_depth
