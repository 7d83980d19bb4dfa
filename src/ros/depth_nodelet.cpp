// DepthNodelet, the parts around the frames: parameters and model loading, the
// subscription that follows the subscribers, dynamic_reconfigure, rejected inputs and the
// diagnostics. The per-frame pipeline and its publishing: depth_nodelet_frame.cpp.
#include "rcvc_depth/ros/depth_nodelet.h"

#include <pcl/console/print.h>
#include <tf2_eigen/tf2_eigen.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <opencv2/imgproc.hpp>
#include <pluginlib/class_list_macros.hpp>

#include "rcvc_depth/core/adapt/model_registry.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/ros/camera_subscription.h"
#include "rcvc_depth/ros/cloud_conversions.h"
#include "rcvc_depth/ros/default_model.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {

namespace {

// "untrained:WxH" builds a random-weight ResNet-18 of that input size (timing, demos).
constexpr char kUntrained[] = "untrained:";

}  // namespace

DepthNodelet::~DepthNodelet() { worker_.stop(); }

void DepthNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();
  std::lock_guard<std::mutex> lock(connect_mutex_);  // connect_cb waits for the publishers

  pnh.param("num_threads", num_threads_, 0);
  pnh.param("warm_up", warm_up_, true);
  pnh.param("queue_size", queue_size_, 5);  // as config/depth.yaml: 1 loses image/info pairs
  int cx = 0, cy = 0, cw = 0, ch = 0;
  pnh.param("crop_x", cx, 0);
  pnh.param("crop_y", cy, 0);
  pnh.param("crop_width", cw, 0);
  pnh.param("crop_height", ch, 0);
  crop_ = (cw > 0 && ch > 0) ? cv::Rect(cx, cy, cw, ch) : cv::Rect();
  const std::string output_size = pnh.param<std::string>("output_size", "model");
  if (output_size != "model" && output_size != "input") {
    NODELET_FATAL("~output_size must be 'model' or 'input', got '%s'", output_size.c_str());
    throw std::runtime_error("rcvc_depth: bad ~output_size '" + output_size + "'");
  }
  output_input_size_ = output_size == "input";
  pnh.param("publish_rgb", publish_rgb_, true);
  pnh.param("publish_relative", publish_relative_, false);
  pnh.param<std::string>("model_key", model_key_, "depth");
  pnh.param<std::string>("target_frame", target_frame_, "");
  pnh.param("tf_timeout", tf_timeout_, 0.1);
  const std::string mode = pnh.param<std::string>("scale_mode", "none");
  core::GroundPlaneConfig g;
  if (mode == "none") {
    scale_mode_ = ScaleMode::kNone;
  } else if (mode == "fixed") {
    scale_mode_ = ScaleMode::kFixed;
  } else if (mode == "camera_height") {
    scale_mode_ = ScaleMode::kCameraHeight;
    pnh.param("ground_roi_top", g.roi_top, g.roi_top);
    pnh.param("ground_max_tilt_deg", g.max_tilt_deg, g.max_tilt_deg);
    pnh.param("ground_window", g.window, g.window);
    pnh.param("ground_min_inlier_ratio", g.min_inlier_ratio, g.min_inlier_ratio);
    pnh.param("ground_min_texture", g.min_texture, g.min_texture);
    // A frame without a ground plane is normal here (the fit says why, in diagnostics);
    // PCL would print its RANSAC failures on every such frame.
    pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);
  } else {
    NODELET_FATAL("~scale_mode must be none, fixed or camera_height, got '%s'", mode.c_str());
    throw std::runtime_error("rcvc_depth: bad ~scale_mode '" + mode + "'");
  }

  load_model(pnh);
  pipeline_ = std::make_unique<core::DepthPipeline>(model_, scale_mode_, g);

  reconfigure_server_ =
      std::make_unique<dynamic_reconfigure::Server<DepthConfig>>(reconfigure_mutex_, pnh);
  reconfigure_server_->setCallback(boost::bind(&DepthNodelet::reconfigure_cb, this,
                                               boost::placeholders::_1, boost::placeholders::_2));

  if (!target_frame_.empty()) {
    tf_buffer_ = std::make_unique<tf2_ros::Buffer>();
    tf_listener_ = std::make_unique<tf2_ros::TransformListener>(*tf_buffer_, nh);
  }

  updater_ = std::make_unique<diagnostic_updater::Updater>(nh, pnh, getName());
  updater_->setHardwareID(model_path_);
  updater_->add("depth", this, &DepthNodelet::diagnose);
  diag_timer_ = nh.createWallTimer(ros::WallDuration(1.0),
                                   [this](const ros::WallTimerEvent&) { updater_->update(); });

  worker_.start(
      [this] {
        threads_used_ = core::configure_threads(num_threads_);  // OpenMP's count is per thread
        if (warm_up_) warm_up();
      },
      [this](Frame& frame) {
        c10::InferenceMode guard;  // grad mode is thread-local
        process(frame);
      },
      [this](Frame& frame, const std::exception& e) {
        reject(std::string("inference failed: ") + e.what(), frame.image->header);
      });

  it_ = std::make_shared<image_transport::ImageTransport>(nh);
  auto cb = boost::bind(&DepthNodelet::connect_cb, this);
  ros::SubscriberStatusCallback rcb = boost::bind(&DepthNodelet::connect_cb, this);
  pub_depth_ = it_->advertiseCamera("depth/image", 1, cb, cb, rcb, rcb);
  pub_color_ = it_->advertise("depth/image_color", 1, cb, cb);
  pub_points_ = nh.advertise<sensor_msgs::PointCloud2>("depth/points", 1, rcb, rcb);
  pub_confidence_ = it_->advertiseCamera("depth/confidence", 1, cb, cb, rcb, rcb);
  if (publish_relative_)
    pub_relative_ = it_->advertiseCamera("depth_relative/image", 1, cb, cb, rcb, rcb);
}

void DepthNodelet::load_model(ros::NodeHandle& pnh) {
  if (!pnh.getParam("model", model_path_) || model_path_.empty()) {
    model_path_ = default_model_path();
    if (model_path_.empty()) {
      NODELET_FATAL(
          "parameter ~model is not set and package rcvc_depth (its models/) is not on "
          "ROS_PACKAGE_PATH: give ~model, a .rcvc checkpoint (or 'untrained:640x192' for a "
          "random-weight network, timing only)");
      throw std::runtime_error("rcvc_depth: ~model not set");
    }
    NODELET_INFO("no ~model given: using the shipped metric default '%s'", model_path_.c_str());
  }
  torch::Device device(torch::kCPU);
  try {
    std::string note;
    device = core::parse_device(pnh.param<std::string>("device", "cpu"), &note);
    if (!note.empty()) NODELET_ERROR("~%s", note.c_str());
  } catch (const std::exception& e) {
    NODELET_FATAL("~device %s", e.what());
    throw;
  }
  try {
    if (model_path_.rfind(kUntrained, 0) == 0) {
      core::ModelCard card;
      if (std::sscanf(model_path_.c_str() + std::strlen(kUntrained), "%dx%d", &card.width,
                      &card.height) != 2)
        throw core::CheckpointError("'" + model_path_ + "': expected untrained:WIDTHxHEIGHT");
      // Its numbers mean nothing in any unit; it stands in for a metric model so that
      // every output can be timed and tested.
      card.metric = true;
      torch::manual_seed(0);
      model_ = std::make_shared<core::DepthModel>(card, device);
      model_->eval();
      model_->fold_batch_norm();
      NODELET_WARN(
          "model '%s': UNTRAINED random-weight ResNet-18 at %dx%d; its depth means "
          "nothing, yet it is published as metres (timing and plumbing only)",
          model_path_.c_str(), card.width, card.height);
    } else {
      model_ = std::make_shared<core::DepthModel>(core::DepthModel::load(model_path_, device));
      const core::ModelCard& c = model_->card();
      NODELET_INFO("model '%s': ResNet-%d %dx%d, %s depth (scale %g), trained on: %s",
                   model_path_.c_str(), c.num_layers, c.width, c.height,
                   c.metric ? "metric" : "relative", c.depth_scale, c.trained_on.c_str());
      if (c.focal_reference > 0)
        NODELET_INFO("model '%s': depth for fx / width %g, scaled by camera_info's fx / width",
                     model_path_.c_str(), c.focal_reference);
    }
  } catch (const std::exception& e) {
    NODELET_FATAL("cannot load model '%s': %s", model_path_.c_str(), e.what());
    throw;
  }
  card_ = model_->card();
}

void DepthNodelet::warm_up() {
  try {
    c10::InferenceMode guard;
    const auto t0 = std::chrono::steady_clock::now();
    const int64_t sizes0 = core::PackedConv::sizes_met_on_this_thread();
    const int64_t timings0 = core::PackedConv::kernel_timings().load();
    torch::manual_seed(0);
    const torch::Tensor x = torch::rand({1, 3, card_.height, card_.width});
    double first_ms = 0;
    for (int i = 0; i < 2; ++i) {
      model_->infer(x.to(model_->device()));
      if (i == 0)
        first_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                       .count();
    }
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    warm_up_ms_ = ms;
    NODELET_INFO(
        "warm-up: 2 forwards at the model's %dx%d in %.0f ms (the first %.0f ms: %ld "
        "convolutions met the size, %ld of them timed their kernels)",
        card_.width, card_.height, ms, first_ms,
        long(core::PackedConv::sizes_met_on_this_thread() - sizes0),
        long(core::PackedConv::kernel_timings().load() - timings0));
  } catch (const std::exception& e) {
    NODELET_ERROR("warm-up failed (the first frame will pay the kernel choice): %s", e.what());
  }
}

void DepthNodelet::connect_cb() {
  std::lock_guard<std::mutex> lock(connect_mutex_);
  const bool wanted = pub_depth_.getNumSubscribers() > 0 || pub_color_.getNumSubscribers() > 0 ||
                      pub_points_.getNumSubscribers() > 0 ||
                      pub_confidence_.getNumSubscribers() > 0 ||
                      (publish_relative_ && pub_relative_.getNumSubscribers() > 0);
  if (!wanted) {
    sub_camera_.shutdown();
  } else if (!sub_camera_) {
    // ~image_transport names the transport (raw when its plugin is missing, with an error).
    std::string note;
    sub_camera_ = subscribe_camera(*it_, "image", queue_size_, &DepthNodelet::camera_cb, this,
                                   getPrivateNodeHandle(), &note);
    std::lock_guard<std::mutex> stats_lock(stats_mutex_);
    transport_note_ = note;
  }
}

void DepthNodelet::camera_cb(const sensor_msgs::ImageConstPtr& image,
                             const sensor_msgs::CameraInfoConstPtr& info) {
  const bool dropped = worker_.offer(Frame{image, info});  // busy: only the newest is kept
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.in;
  if (dropped) ++stats_.dropped;
}

void DepthNodelet::reconfigure_cb(DepthConfig& config, uint32_t) {
  std::lock_guard<std::mutex> lock(config_mutex_);
  config_ = config;
}

void DepthNodelet::reject(const std::string& what, const std_msgs::Header& header) {
  // Throttled per distinct message: two different bad inputs in a row are both named.
  bool log = false;
  {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    log = log_throttle_.drop(what, &stats_.rejected, &last_error_);
  }
  if (log)
    NODELET_ERROR("dropped frame (stamp %.3f, frame '%s'): %s", header.stamp.toSec(),
                  header.frame_id.c_str(), what.c_str());
}

std::string DepthNodelet::withheld_reason() const {
  return core::withheld_reason(scale_mode_, model_path_, scale_note_);
}

void DepthNodelet::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  const ros::WallTime now = ros::WallTime::now();
  const double dt = last_diag_.isZero() ? 0.0 : (now - last_diag_).toSec();
  const Stats& s = stats_;
  const Stats& p = last_stats_;
  const long out = s.out - p.out;
  auto rate = [dt](long n) { return dt > 0.0 ? n / dt : 0.0; };
  const core::ModelCard& card = card_;
  const bool metric = core::has_metric_scale(scale_mode_, card.metric, scale_valid_);
  std::string mode;
  switch (scale_mode_) {
    case ScaleMode::kNone:
      mode = card.metric ? "none (model card: metric)"
                         : "none: relative model, depth/image and depth/points not published";
      break;
    case ScaleMode::kFixed:
      mode = "fixed";
      break;
    case ScaleMode::kCameraHeight:
      mode = scale_valid_ ? "camera_height"
                          : "camera_height: no valid ground fit yet, no metric output";
      break;
  }
  stat.add("input rate (Hz)", rate(s.in - p.in));
  stat.add("output rate (Hz)", rate(out));
  stat.add("inference (ms)", out > 0 ? (s.infer_ms_sum - p.infer_ms_sum) / out : 0.0);
  const double latency = out > 0 ? (s.latency_ms_sum - p.latency_ms_sum) / out : 0.0;
  if (std::abs(latency) < 3.6e6) {
    stat.add("latency now - stamp (ms)", latency);
  } else {  // an hour or more: the stamps come from another clock, not a slow pipeline
    char text[160];
    std::snprintf(text, sizeof text,
                  "n/a: image stamps are %.3g s from this node's clock (a bag played "
                  "without /use_sim_time and rosbag play --clock?)",
                  latency / 1e3);
    stat.add("latency now - stamp (ms)", std::string(text));
  }
  stat.add("frames in", s.in);
  stat.add("frames out", s.out);
  stat.add("dropped frames (model busy)", s.dropped);
  stat.add("rejected frames (bad input)", s.rejected);
  stat.add("frames without metric scale (not on depth/image, depth/points)", s.withheld);
  stat.add("relative depth", publish_relative_ ? std::string("depth_relative/image")
                                               : std::string("off (~publish_relative)"));
  stat.add("last error", last_error_);
  stat.add("image transport", transport_note_.empty() ? std::string("as asked") : transport_note_);
  stat.add("scale mode", mode);
  stat.add("scale", scale_);
  if (scale_mode_ == ScaleMode::kCameraHeight) {
    stat.add("ground fits valid", fits_valid_);
    stat.add("ground fits rejected", fits_rejected_);
    stat.add("last ground fit", scale_note_.empty() ? std::string("ok") : scale_note_);
  }
  stat.add("model", model_path_);
  stat.add("weights version", weights_version_seen_);
  stat.add("weights", weights_note_);
  stat.add("torch threads", threads_used_.load());
  stat.add("warm-up (ms)", warm_up_ms_.load());
  stat.add("convolution sizes first met by frames", sizes_met_by_frames_.load());
  if (s.rejected > p.rejected)
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN, "rejecting frames: " + last_error_);
  else if (!transport_note_.empty())
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN, transport_note_);
  else if (!metric)
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN, withheld_reason());
  else
    stat.summary(diagnostic_msgs::DiagnosticStatus::OK,
                 s.out > 0 ? "depth in metres" : "waiting for frames");
  last_stats_ = stats_;
  last_diag_ = now;
}

}  // namespace ros_layer
}  // namespace rcvc_depth

PLUGINLIB_EXPORT_CLASS(rcvc_depth::ros_layer::DepthNodelet, nodelet::Nodelet)
