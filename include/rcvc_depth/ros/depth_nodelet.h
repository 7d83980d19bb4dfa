// rcvc_depth/DepthNodelet: camera image + camera_info in; depth image (32FC1 metres,
// REP 118), its camera_info, a colour view and a PCL point cloud out. depth/image and
// depth/points carry metres only: a relative model's depth reaches them once a scale is
// known (scale_mode fixed, or camera_height after its first valid ground fit); the
// model's own units are published on depth_relative/image when ~publish_relative asks.
// Inference runs on a worker thread behind a one-slot latest-frame queue: a slow model drops frames
// (and counts them), it never builds a backlog. Subscribes to the camera only while an output has a
// subscriber.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <dynamic_reconfigure/server.h>
#include <image_transport/image_transport.h>
#include <nodelet/nodelet.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "rcvc_depth/DepthConfig.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/depth_pipeline.h"
#include "rcvc_depth/core/infer/latest_worker.h"
#include "rcvc_depth/ros/log_throttle.h"

namespace rcvc_depth {
namespace ros_layer {

using ScaleMode = core::ScaleMode;

class DepthNodelet : public nodelet::Nodelet {
 public:
  ~DepthNodelet() override;

 private:
  struct Frame {
    sensor_msgs::ImageConstPtr image;
    sensor_msgs::CameraInfoConstPtr info;
  };

  void onInit() override;
  void load_model(ros::NodeHandle& pnh);
  // Two forwards of a random image at the model's size (worker thread; errors logged).
  void warm_up();
  void connect_cb();
  void camera_cb(const sensor_msgs::ImageConstPtr& image,
                 const sensor_msgs::CameraInfoConstPtr& info);
  void reconfigure_cb(DepthConfig& config, uint32_t level);
  // A frame through the core::DepthPipeline, and its outputs published.
  void process(const Frame& frame);
  // The newest weights the adaptation nodelet published under ~model_key, if not in use yet.
  void take_published_weights();
  core::DepthSettings depth_settings(const DepthConfig& cfg) const;
  void publish_cloud(const std_msgs::Header& header, const core::DepthFrame& frame,
                     double voxel_leaf);
  void reject(const std::string& what, const std_msgs::Header& header);
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat);
  std::string withheld_reason() const;  // why no metric output (stats_mutex_ held)

  // Subscriptions
  std::shared_ptr<image_transport::ImageTransport> it_;
  image_transport::CameraSubscriber sub_camera_;
  std::mutex connect_mutex_;

  // Publications
  image_transport::CameraPublisher pub_depth_;
  image_transport::Publisher pub_color_;
  ros::Publisher pub_points_;
  image_transport::CameraPublisher pub_relative_;  // ~publish_relative only
  image_transport::CameraPublisher pub_confidence_;  // depth/confidence (~flip_confidence)

  // Fixed parameters (read once in onInit)
  std::string model_path_;
  int num_threads_ = 0;
  int queue_size_ = 1;
  cv::Rect crop_;
  bool output_input_size_ = false;
  bool publish_rgb_ = true;
  bool publish_relative_ = false;
  std::string target_frame_;
  double tf_timeout_ = 0.1;
  ScaleMode scale_mode_ = ScaleMode::kNone;

  // Runtime parameters (dynamic_reconfigure), guarded by config_mutex_
  std::mutex config_mutex_;
  DepthConfig config_;
  std::unique_ptr<dynamic_reconfigure::Server<DepthConfig>> reconfigure_server_;
  boost::recursive_mutex reconfigure_mutex_;

  // State
  // The weights in use: the ~model file's, or the newest the adaptation nodelet published
  // under ~model_key (picked up between frames; only the worker thread touches it).
  std::shared_ptr<core::DepthModel> model_;
  std::string model_key_;
  uint64_t weights_version_ = 0;  // 0: the ~model file
  // The rules of a frame, with model_ and the ground fit's state (worker thread only).
  std::unique_ptr<core::DepthPipeline> pipeline_;
  std::unique_ptr<tf2_ros::Buffer> tf_buffer_;
  std::unique_ptr<tf2_ros::TransformListener> tf_listener_;
  core::LatestWorker<Frame> worker_;  // inference, one frame in the slot

  // Statistics for diagnostics, guarded by stats_mutex_
  std::mutex stats_mutex_;
  struct Stats {
    long in = 0, out = 0, dropped = 0, rejected = 0;
    long withheld = 0;  // frames whose depth had no metric scale: no depth/image, depth/points
    double infer_ms_sum = 0, latency_ms_sum = 0;
  } stats_, last_stats_;
  ros::WallTime last_diag_ = ros::WallTime(0);
  std::string last_error_;
  std::string transport_note_;  // ~image_transport could not be loaded (raw instead)
  LogThrottle log_throttle_;    // per-message, guarded by stats_mutex_
  double scale_ = 1.0;
  bool scale_valid_ = false;
  std::string scale_note_;
  long fits_valid_ = 0, fits_rejected_ = 0;
  std::atomic<int> threads_used_{0};
  // The warm-up (~warm_up): forwards at the model's size on the worker thread before the
  // first frame, so that frame does not pay each convolution's kernel choice.
  bool warm_up_ = true;
  std::atomic<double> warm_up_ms_{0.0};  // 0: none done
  // Convolution sizes first met by the frames' forwards (PackedConv, counted on the worker
  // thread only: an adaptation nodelet's networks in the same manager are not counted).
  std::atomic<int64_t> sizes_met_by_frames_{0};
  uint64_t weights_version_seen_ = 0;  // for diagnostics (stats_mutex_)
  std::string weights_note_ = "the ~model file";
  core::ModelCard card_;  // of the weights in use, for diagnostics (stats_mutex_)
  std::unique_ptr<diagnostic_updater::Updater> updater_;
  ros::WallTimer diag_timer_;
};

}  // namespace ros_layer
}  // namespace rcvc_depth
