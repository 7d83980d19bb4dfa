// DepthNodelet, the per-frame work (on the worker thread): the image checked and converted,
// the frame through core::DepthPipeline (inference, scale, metric gating, NaN, the cloud's
// points and colours: the rules live there), then the depth image and camera_info, the
// colour view, the cloud (optionally in ~target_frame) and what reaches the metric topics.
// The rest of the nodelet: depth_nodelet.cpp.
#include <tf2_eigen/tf2_eigen.h>

#include "rcvc_depth/core/adapt/model_registry.h"
#include "rcvc_depth/ros/cloud_conversions.h"
#include "rcvc_depth/ros/depth_nodelet.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {

void DepthNodelet::process(const Frame& frame) {
  const sensor_msgs::Image& msg = *frame.image;
  const std_msgs::Header& header = msg.header;  // every output carries the input's header
  cv::Mat image;
  core::ColorOrder order;
  std::string err = image_to_mat(msg, &image, &order);
  if (err.empty()) err = check_camera_info(*frame.info, msg);
  if (err.empty()) err = core::crop_error(crop_, image.size());
  if (!err.empty()) return reject(err, header);
  DepthConfig cfg;
  {
    std::lock_guard<std::mutex> lock(config_mutex_);
    cfg = config_;
  }
  take_published_weights();
  sensor_msgs::CameraInfo info_in = *frame.info;
  if (info_in.width == 0 || info_in.height == 0) {  // size-less camera_info: the image's
    info_in.width = msg.width;
    info_in.height = msg.height;
  }
  const core::DepthSettings settings = depth_settings(cfg);
  core::DepthFrame out = pipeline_->run(image, order, intrinsics_from(info_in), settings);
  sizes_met_by_frames_ += out.sizes_met;

  auto depth_info = [&] {
    auto info = boost::make_shared<sensor_msgs::CameraInfo>(
        scaled_camera_info(info_in, out.depth.cols, out.depth.rows, crop_));
    info->header = header;
    return info;
  };
  if (publish_relative_ && pub_relative_.getNumSubscribers() > 0)
    pub_relative_.publish(depth_image_msg(header, out.relative), depth_info());  // unscaled
  // Metres only when they are metres (REP 118): otherwise depth/image and depth/points
  // stay silent (out.withheld says why).
  if (out.metric && pub_depth_.getNumSubscribers() > 0)
    pub_depth_.publish(depth_image_msg(header, out.depth), depth_info());
  // The flip agreement is unitless: published whether or not depth is metres.
  if (!out.confidence.empty() && pub_confidence_.getNumSubscribers() > 0)
    pub_confidence_.publish(depth_image_msg(header, out.confidence), depth_info());
  if (pub_color_.getNumSubscribers() > 0)  // a picture: shown in any unit
    pub_color_.publish(bgr8_image_msg(header, core::DepthPipeline::color_view(out, settings)));
  if (out.metric && pub_points_.getNumSubscribers() > 0) {
    core::DepthPipeline::cloud(out, settings);
    publish_cloud(header, out, cfg.voxel_leaf);
  }

  const double latency_ms = (ros::Time::now() - header.stamp).toSec() * 1e3;
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.out;
  const bool warn_withheld = !out.metric && log_throttle_.should_log("withheld");
  if (!out.metric) ++stats_.withheld;
  stats_.infer_ms_sum += out.infer_ms;
  stats_.latency_ms_sum += latency_ms;
  scale_ = out.scale;
  scale_valid_ = out.scale_valid;
  scale_note_ = out.scale_note;
  fits_valid_ = out.fits_valid;
  fits_rejected_ = out.fits_rejected;
  if (warn_withheld) NODELET_WARN("%s", out.withheld.c_str());
}

void DepthNodelet::take_published_weights() {
  // Weights handed over by the adaptation nodelet: a pointer swap between two frames.
  if (model_key_.empty()) return;
  const core::ModelRegistry& registry = core::ModelRegistry::instance();
  if (registry.version(model_key_) == weights_version_) return;
  core::PublishedModel p = registry.get(model_key_);
  model_ = std::move(p.model);
  pipeline_->set_model(model_);
  weights_version_ = p.version;
  std::lock_guard<std::mutex> lock(stats_mutex_);
  weights_version_seen_ = p.version;
  weights_note_ = p.note;
  card_ = model_->card();
}

core::DepthSettings DepthNodelet::depth_settings(const DepthConfig& cfg) const {
  core::DepthSettings s;
  s.crop = crop_;
  s.output_input_size = output_input_size_;
  s.scale_factor = cfg.scale_factor;
  s.camera_height = cfg.camera_height;
  s.decimation = cfg.decimation;
  s.min_depth = cfg.min_depth;
  s.max_depth = cfg.max_depth;
  s.edge_threshold = cfg.edge_threshold;
  // The second inference only while its result is used: depth/confidence has a subscriber,
  // or min_confidence thins a cloud that has one.
  s.flip_confidence = cfg.flip_confidence &&
                      (pub_confidence_.getNumSubscribers() > 0 ||
                       (cfg.min_confidence > 0 && pub_points_.getNumSubscribers() > 0));
  s.min_confidence = cfg.min_confidence;
  s.cloud_colors = publish_rgb_;
  s.view_min_depth = cfg.color_min_depth;
  s.view_max_depth = cfg.color_max_depth;
  s.view_auto = cfg.color_auto;
  s.model_name = model_path_;
  return s;
}

void DepthNodelet::publish_cloud(const std_msgs::Header& header, const core::DepthFrame& frame,
                                 double voxel_leaf) {
  CloudOptions options;
  options.voxel_leaf = voxel_leaf;
  std_msgs::Header cloud_header = header;
  if (!target_frame_.empty() && target_frame_ != header.frame_id) {
    try {
      options.transform = tf2::transformToEigen(tf_buffer_->lookupTransform(
          target_frame_, header.frame_id, header.stamp, ros::Duration(tf_timeout_)));
      cloud_header.frame_id = target_frame_;
    } catch (const tf2::TransformException& e) {
      return reject("no transform '" + header.frame_id + "' -> '" + target_frame_ +
                        "' for depth/points: " + e.what(),
                    header);
    }
  }
  pub_points_.publish(make_cloud(cloud_header, frame.points, frame.point_colors, options));
}

}  // namespace ros_layer
}  // namespace rcvc_depth
