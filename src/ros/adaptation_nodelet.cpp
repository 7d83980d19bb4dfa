#include "rcvc_depth/ros/adaptation_nodelet.h"

#include <tf2_eigen/tf2_eigen.h>

#include <cstring>
#include <pluginlib/class_list_macros.hpp>
#include <sstream>

#include "rcvc_depth/Consistency.h"
#include "rcvc_depth/core/adapt/adaptation.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/ros/camera_subscription.h"
#include "rcvc_depth/ros/default_model.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {

namespace {

// The image message a window's frame came from (the camera callback's frame source).
const sensor_msgs::Image& image_of(const core::AcceptedFrame& frame) {
  return *std::any_cast<const sensor_msgs::ImageConstPtr&>(frame.source());
}

}  // namespace

AdaptationNodelet::~AdaptationNodelet() {
  worker_.stop();
  // Nothing learnt is lost: the steps since the last checkpoint are written on the way out.
  std::lock_guard<std::mutex> lock(adapter_mutex_);
  if (adapter_ && save_on_shutdown_ && adapter_->config().fine_tune &&
      !adapter_->config().checkpoint_dir.empty() && adapter_->step() > saved_at_step_) {
    try {
      const std::string path = adapter_->save_checkpoint();
      NODELET_INFO("adaptation: saved %s on shutdown", path.c_str());
    } catch (const std::exception& e) {
      NODELET_ERROR("adaptation: checkpoint on shutdown failed: %s", e.what());
    }
  }
}

void AdaptationNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();

  core::AdaptationConfig cfg;
  if (!pnh.getParam("model", cfg.model_path) || cfg.model_path.empty()) {
    cfg.model_path = default_model_path();
    if (cfg.model_path.empty()) {
      NODELET_FATAL(
          "parameter ~model is not set and package rcvc_depth (its models/) is not on "
          "ROS_PACKAGE_PATH: give ~model, the .rcvc checkpoint to adapt");
      throw std::runtime_error("rcvc_depth adaptation: ~model not set");
    }
    NODELET_INFO("no ~model given: adapting the shipped metric default '%s'",
                 cfg.model_path.c_str());
  }
  try {
    std::string note;
    cfg.device = core::parse_device(pnh.param<std::string>("device", "cpu"), &note);
    if (!note.empty()) NODELET_ERROR("~%s", note.c_str());
  } catch (const std::exception& e) {
    NODELET_FATAL("~device %s", e.what());
    throw;
  }
  pnh.param("num_threads", num_threads_, 1);
  pnh.param("use_tf_poses", use_tf_poses_, false);
  pnh.param<std::string>("odom_frame", odom_frame_, "odom");
  pnh.param("tf_timeout", tf_timeout_, 0.05);
  pnh.param("stride_frames", stride_frames_, 1);
  pnh.param("stride_metres", stride_metres_, 0.0);
  pnh.param("publish_error_image", publish_error_image_, true);
  pnh.param("warn_threshold", warn_threshold_, 0.2);
  pnh.param("warn_windows", warn_windows_, 5);
  pnh.param("save_on_shutdown", save_on_shutdown_, true);
  stride_frames_ = std::max(1, stride_frames_);
  builder_ = core::WindowBuilder({stride_frames_, stride_metres_});

  cfg.use_given_poses = use_tf_poses_;
  pnh.param("pose_scale", cfg.pose_scale, 0.0);
  pnh.param("use_dfa", cfg.objective.use_dfa, cfg.objective.use_dfa);
  pnh.param("use_vda", cfg.objective.use_vda, cfg.objective.use_vda);
  pnh.param("fine_tune", cfg.fine_tune, false);
  pnh.param("learning_rate", cfg.learning_rate, cfg.learning_rate);
  std::string parts;
  pnh.param<std::string>("train_parts", parts, "encoder,decoder,pose");
  cfg.train_parts = core::parse_train_parts(parts);
  pnh.param("steps_per_window", cfg.steps_per_window, cfg.steps_per_window);
  pnh.param("max_update_rate", cfg.max_update_rate, cfg.max_update_rate);
  pnh.param("holdout_every", cfg.holdout_every, cfg.holdout_every);
  pnh.param("guard_threshold", cfg.guard_threshold, cfg.guard_threshold);
  pnh.param("drift_limit", cfg.drift_limit, cfg.drift_limit);
  pnh.param("anchor_frames", cfg.anchor_frames, cfg.anchor_frames);
  pnh.param("snapshot_every", cfg.snapshot_every, cfg.snapshot_every);
  pnh.param<std::string>("model_key", cfg.registry_key, "depth");
  pnh.param<std::string>("checkpoint_dir", cfg.checkpoint_dir, "");
  pnh.param("checkpoint_every", cfg.checkpoint_every, cfg.checkpoint_every);
  pnh.param("resume", cfg.resume, false);
  if (cfg.fine_tune && cfg.holdout_every < 2) {
    NODELET_FATAL("~holdout_every must be >= 2 with fine_tune (the guard needs held-out windows)");
    throw std::runtime_error("rcvc_depth adaptation: bad ~holdout_every");
  }
  try {
    adapter_ = std::make_unique<core::OnlineAdapter>(cfg);
  } catch (const std::exception& e) {
    NODELET_FATAL("adaptation: cannot start from model '%s': %s", cfg.model_path.c_str(), e.what());
    throw;
  }
  saved_at_step_ = adapter_->step();
  const auto& loaded = adapter_->loaded_components();
  const bool has_pose = std::find(loaded.begin(), loaded.end(), "pose") != loaded.end();
  if (!has_pose && !use_tf_poses_)
    NODELET_WARN(
        "adaptation: '%s' has no PoseNet; PoseNet starts from random weights, so "
        "consistency is meaningless until it learns: set use_tf_poses",
        cfg.model_path.c_str());
  for (const std::string& bad : adapter_->resume_skipped())
    NODELET_WARN("adaptation: resume passed over a damaged checkpoint: %s", bad.c_str());
  NODELET_INFO(
      "adaptation: %s%s, %dx%d, fine_tune %s, poses from %s", cfg.model_path.c_str(),
      adapter_->resumed_from().empty() ? "" : (" resumed from " + adapter_->resumed_from()).c_str(),
      adapter_->card().width, adapter_->card().height, cfg.fine_tune ? "on" : "off",
      use_tf_poses_ ? ("TF " + odom_frame_ + " -> camera").c_str() : "PoseNet");

  if (use_tf_poses_ || stride_metres_ > 0) {
    tf_buffer_ = std::make_unique<tf2_ros::Buffer>();
    tf_listener_ = std::make_unique<tf2_ros::TransformListener>(*tf_buffer_, nh);
  }
  pub_consistency_ = nh.advertise<rcvc_depth::Consistency>("adaptation/consistency", 10);
  it_ = std::make_shared<image_transport::ImageTransport>(nh);
  pub_error_ = it_->advertise("adaptation/error_image", 1);
  save_srv_ = pnh.advertiseService("save_checkpoint", &AdaptationNodelet::save_cb, this);

  updater_ = std::make_unique<diagnostic_updater::Updater>(nh, pnh, getName());
  updater_->setHardwareID(cfg.model_path);
  updater_->add("adaptation", this, &AdaptationNodelet::diagnose);
  diag_timer_ = nh.createWallTimer(ros::WallDuration(1.0),
                                   [this](const ros::WallTimerEvent&) { updater_->update(); });

  worker_.start([this] { core::configure_threads(num_threads_); },
                [this](Window& w) { process(w); },
                [this](Window& w, const std::exception& e) {
                  reject(std::string("adaptation failed: ") + e.what(), image_of(w[1]).header);
                });
  // A monitor, not an on-demand output: it always listens.
  std::string note;
  sub_camera_ = subscribe_camera(*it_, "image", 5, &AdaptationNodelet::camera_cb, this, pnh, &note);
  if (!note.empty()) {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    last_error_ = note;
  }
}

std::optional<Eigen::Isometry3d> AdaptationNodelet::lookup_pose(const std_msgs::Header& header) {
  if (!tf_buffer_) return std::nullopt;
  try {
    return tf2::transformToEigen(tf_buffer_->lookupTransform(
        odom_frame_, header.frame_id, header.stamp, ros::Duration(tf_timeout_)));
  } catch (const tf2::TransformException& e) {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    ++stats_.no_tf;
    last_note_ = std::string("no TF ") + odom_frame_ + " -> " + header.frame_id + ": " + e.what();
    return std::nullopt;
  }
}

void AdaptationNodelet::camera_cb(const sensor_msgs::ImageConstPtr& image,
                                  const sensor_msgs::CameraInfoConstPtr& info) {
  {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    ++stats_.frames;
  }
  core::StreamFrame frame;
  std::string err = image_to_mat(*image, &frame.image, &frame.order);
  if (err.empty()) err = check_camera_info(*info, *image);
  if (err.empty() && !std::isfinite(image->header.stamp.toSec())) err = "stamp is not finite";
  if (!err.empty()) return reject(err, image->header);

  // The image is converted once: the window that first needs the frame prepares it from
  // this view of the message's pixels, and the message stays with the frame.
  const core::PinholeIntrinsics K = intrinsics_from(*info);
  frame.fx = K.fx;
  frame.fy = K.fy;
  frame.cx = K.cx;
  frame.cy = K.cy;
  frame.stamp = image->header.stamp.toSec();
  frame.width = static_cast<int>(image->width);
  frame.height = static_cast<int>(image->height);
  frame.source = image;
  if (use_tf_poses_ || stride_metres_ > 0)
    frame.pose = [this, &image] { return lookup_pose(image->header); };
  core::WindowBuilder::Added added;
  {
    std::lock_guard<std::mutex> lock(frames_mutex_);
    added = builder_.add(std::move(frame));
  }
  if (!added.accepted) return;
  const bool skipped = added.window && worker_.offer(*added.window);
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.accepted;
  if (skipped) ++stats_.skipped;
}

void AdaptationNodelet::process(const Window& w) {
  const ros::WallTime t0 = ros::WallTime::now();
  core::WindowResult r;
  {
    std::lock_guard<std::mutex> lock(adapter_mutex_);
    r = core::process_window(*adapter_, w);  // each frame prepared once, by its first window
  }
  const double step_s = (ros::WallTime::now() - t0).toSec();

  rcvc_depth::ConsistencyPtr msg(new rcvc_depth::Consistency);
  msg->header = image_of(w[1]).header;
  msg->previous_stamp = image_of(w[0]).header.stamp;
  msg->next_stamp = image_of(w[2]).header.stamp;
  msg->pose_source = r.pose_source == "given" ? "tf" : "posenet";
  msg->photometric = r.terms.photometric.item<float>();
  msg->smoothness = r.terms.smoothness.item<float>();
  msg->reconstruction = r.terms.re.item<float>();
  msg->feature_alignment = r.terms.df.item<float>();
  msg->dfa = r.terms.dfa.item<float>();
  msg->vda = r.terms.vda.item<float>();
  msg->total = r.terms.total.item<float>();
  msg->held_out = r.held_out;
  msg->updated = r.updated;
  msg->rolled_back = r.rolled_back;
  msg->step = static_cast<uint64_t>(r.step);
  msg->weights_version = r.weights_version;
  msg->step_time = static_cast<float>(step_s);
  pub_consistency_.publish(msg);
  if (publish_error_image_ && pub_error_.getNumSubscribers() > 0)
    pub_error_.publish(
        depth_image_msg(image_of(w[1]).header, core::tensor_to_mat(r.terms.error_map)));

  // use_tf_poses, yet PoseNet's poses were used: say so (a window without TF for a frame, or
  // TF that shows no motion, so the translation's scale cannot come from it).
  std::string fallback;
  if (use_tf_poses_ && r.pose_source != "given") {
    fallback = (w[0].pose() && w[1].pose() && w[2].pose())
                   ? "TF shows no motion across the window: PoseNet's poses used instead"
                   : "no TF " + odom_frame_ +
                         " -> camera for a frame of the window: PoseNet's "
                         "poses used instead";
  }
  if (r.rolled_back) NODELET_WARN("adaptation: %s", r.note.c_str());
  if (r.snapshot)
    NODELET_INFO("adaptation: weights version %lu (step %ld) handed to the depth nodelet",
                 static_cast<unsigned long>(r.weights_version), static_cast<long>(r.step));
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.windows;
  stats_.last_total = msg->total;
  stats_.total_sum += msg->total;
  stats_.step_s_sum += step_s;
  stats_.steps = r.step;
  stats_.weights_version = r.weights_version;
  if (r.updated) ++stats_.updates;
  if (r.rolled_back) ++stats_.rollbacks;
  if (r.updated && std::isfinite(r.drift)) stats_.drift = r.drift;
  if (!fallback.empty()) {
    ++stats_.posenet_fallback;
    last_fallback_ = fallback;
    if (log_throttle_.should_log(fallback))
      NODELET_WARN("adaptation: window at stamp %.3f: %s", msg->header.stamp.toSec(),
                   fallback.c_str());
  }
  const bool bad = !std::isfinite(msg->total) || msg->total > warn_threshold_;
  stats_.bad_windows_in_row = bad ? stats_.bad_windows_in_row + 1 : 0;
  pose_source_ = msg->pose_source;
  if (!r.note.empty()) last_note_ = r.note;
  if (!r.checkpoint.empty()) {
    last_checkpoint_ = r.checkpoint;
    saved_at_step_ = r.step;
  }
}

bool AdaptationNodelet::save_cb(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  try {
    std::lock_guard<std::mutex> lock(adapter_mutex_);
    res.message = adapter_->save_checkpoint();
    res.success = true;
    std::lock_guard<std::mutex> slock(stats_mutex_);
    saved_at_step_ = adapter_->step();
    last_checkpoint_ = res.message;
  } catch (const std::exception& e) {
    res.success = false;
    res.message = std::string("checkpoint not written: ") + e.what();
    NODELET_ERROR("adaptation: %s", res.message.c_str());
  }
  return true;
}

void AdaptationNodelet::reject(const std::string& what, const std_msgs::Header& header) {
  bool log = false;
  {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    log = log_throttle_.drop(what, &stats_.rejected, &last_error_);
  }
  if (log)
    NODELET_ERROR("adaptation: dropped frame (stamp %.3f, frame '%s'): %s", header.stamp.toSec(),
                  header.frame_id.c_str(), what.c_str());
}

void AdaptationNodelet::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  const Stats& s = stats_;
  stat.add("frames in", s.frames);
  stat.add("frames accepted (stride)", s.accepted);
  stat.add("windows", s.windows);
  stat.add("windows skipped (busy)", s.skipped);
  stat.add("rejected frames (bad input)", s.rejected);
  stat.add("last error", last_error_);
  stat.add("consistency (last total)", s.last_total);
  stat.add("consistency (mean total)", s.windows > 0 ? s.total_sum / s.windows : 0.0);
  stat.add("seconds per window", s.windows > 0 ? s.step_s_sum / s.windows : 0.0);
  stat.add("pose source", pose_source_);
  stat.add("frames without TF", s.no_tf);
  if (use_tf_poses_) {
    stat.add("windows on PoseNet instead of TF", s.posenet_fallback);
    stat.add("last PoseNet fallback", last_fallback_);
  }
  stat.add("fine-tuning steps", s.steps);
  stat.add("updates kept", s.updates);
  stat.add("rollbacks", s.rollbacks);
  stat.add("depth drift from the offline model", s.drift);
  stat.add("weights version", s.weights_version);
  stat.add("last checkpoint", last_checkpoint_);
  stat.add("last note", last_note_);
  if (s.bad_windows_in_row >= warn_windows_)
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN,
                 "consistency worse than " + std::to_string(warn_threshold_) + " for " +
                     std::to_string(s.bad_windows_in_row) +
                     " windows: depth not to be trusted now");
  else if (s.rejected > rejected_at_last_diag_)
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN, "rejecting frames: " + last_error_);
  else if (s.posenet_fallback > fallback_at_last_diag_)
    stat.summary(diagnostic_msgs::DiagnosticStatus::WARN, last_fallback_);
  else
    stat.summary(diagnostic_msgs::DiagnosticStatus::OK,
                 s.windows > 0 ? "consistent" : "waiting for three frames");
  rejected_at_last_diag_ = s.rejected;
  fallback_at_last_diag_ = s.posenet_fallback;
}

}  // namespace ros_layer
}  // namespace rcvc_depth

PLUGINLIB_EXPORT_CLASS(rcvc_depth::ros_layer::AdaptationNodelet, nodelet::Nodelet)
