// DepthNodelet, the per-frame pipeline (on the worker thread): the image checked and
// converted, inference, the scale (fixed / camera_height ground fit), the depth image and
// camera_info, the colour view, the cloud (optionally in ~target_frame), and what reaches
// the metric topics. The rest of the nodelet: depth_nodelet.cpp.
#include "rcvc_depth/ros/depth_nodelet.h"

#include <pcl/console/print.h>
#include <tf2_eigen/tf2_eigen.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/model_registry.h"
#include "rcvc_depth/core/nets/layout.h"
#include "rcvc_depth/core/tensor_image.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/ros/cloud_conversions.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {

namespace {

// Pixel (j * d, i * d) of `image` at row i, column j: the grid core::backproject uses.
cv::Mat decimate(const cv::Mat& image, int d) {
  if (d <= 1) return image;
  cv::Mat out(core::decimated_size(image.rows, d), core::decimated_size(image.cols, d),
              image.type());
  for (int i = 0; i < out.rows; ++i)
    for (int j = 0; j < out.cols; ++j) out.at<cv::Vec3b>(i, j) = image.at<cv::Vec3b>(i * d, j * d);
  return out;
}

}  // namespace

void DepthNodelet::process(const Frame& frame) {
  const sensor_msgs::Image& msg = *frame.image;
  cv::Mat image;
  core::ColorOrder order;
  std::string err = image_to_mat(msg, &image, &order);
  if (err.empty()) err = check_camera_info(*frame.info, msg);
  if (err.empty() && crop_.area() > 0 && (crop_ & cv::Rect(0, 0, image.cols, image.rows)) != crop_)
    err = "crop " + std::to_string(crop_.width) + "x" + std::to_string(crop_.height) + "+" +
          std::to_string(crop_.x) + "+" + std::to_string(crop_.y) + " does not fit the image " +
          std::to_string(image.cols) + "x" + std::to_string(image.rows);
  if (!err.empty()) return reject(err, msg.header);
  if (crop_.area() > 0) image = image(crop_);

  DepthConfig cfg;
  {
    std::lock_guard<std::mutex> lock(config_mutex_);
    cfg = config_;
  }
  // Weights handed over by the adaptation nodelet: a pointer swap between two frames.
  if (!model_key_.empty()) {
    const core::ModelRegistry& registry = core::ModelRegistry::instance();
    if (registry.version(model_key_) != weights_version_) {
      core::PublishedModel p = registry.get(model_key_);
      model_ = std::move(p.model);
      weights_version_ = p.version;
      std::lock_guard<std::mutex> lock(stats_mutex_);
      weights_version_seen_ = p.version;
      weights_note_ = p.note;
      card_ = model_->card();
    }
  }
  const ros::WallTime t0 = ros::WallTime::now();
  const int64_t sizes0 = core::PackedConv::sizes_met_on_this_thread();
  const core::DepthOutput inferred = model_->infer(image, order, output_input_size_);
  sizes_met_by_frames_ += core::PackedConv::sizes_met_on_this_thread() - sizes0;
  cv::Mat depth = core::tensor_to_mat(inferred.depth);
  const double infer_ms = (ros::WallTime::now() - t0).toSec() * 1e3;

  sensor_msgs::CameraInfo info_in = *frame.info;
  if (info_in.width == 0 || info_in.height == 0) {  // size-less camera_info: the image's
    info_in.width = msg.width;
    info_in.height = msg.height;
  }
  const core::PinholeIntrinsics K =
      core::crop_and_resize(intrinsics_from(info_in), crop_, depth.cols, depth.rows);

  double scale = 1.0;
  bool scale_valid = true;
  std::string note;
  long fits_valid = 0, fits_rejected = 0;
  if (scale_mode_ == ScaleMode::kFixed) {
    scale = cfg.scale_factor;
  } else if (scale_mode_ == ScaleMode::kCameraHeight) {
    height_scale_->set_camera_height(cfg.camera_height);
    const core::GroundFit fit = height_scale_->update(depth, K, image);
    scale = height_scale_->scale();
    scale_valid = height_scale_->has_scale();
    fits_valid = height_scale_->valid_fits();
    fits_rejected = height_scale_->rejected_fits();
    if (!fit.valid) note = fit.reason;
  }
  // Metres only when they are metres (REP 118): the card says metric, the user gave the
  // scale, or the ground fit found it. Otherwise depth/image and depth/points stay silent.
  const bool metric = has_metric_scale(card_, scale_valid);
  core::invalidate_out_of_range(depth, 0.0, 0.0);  // NaN for anything non-finite

  const std_msgs::Header& header = msg.header;  // every output carries the input's header
  auto depth_info = [&] {
    auto info = boost::make_shared<sensor_msgs::CameraInfo>(
        scaled_camera_info(info_in, depth.cols, depth.rows, crop_));
    info->header = header;
    return info;
  };
  if (publish_relative_ && pub_relative_.getNumSubscribers() > 0)
    pub_relative_.publish(depth_image_msg(header, depth), depth_info());  // before scaling
  if (scale != 1.0) depth *= scale;

  if (metric && pub_depth_.getNumSubscribers() > 0)
    pub_depth_.publish(depth_image_msg(header, depth), depth_info());
  if (pub_color_.getNumSubscribers() > 0) {  // a picture: shown in any unit
    pub_color_.publish(
        bgr8_image_msg(header, core::colorize_inverse_depth(depth, cfg.color_min_depth,
                                                            cfg.color_max_depth, cfg.color_auto)));
  }
  if (metric && pub_points_.getNumSubscribers() > 0) {
    const int d = std::max(1, cfg.decimation);
    const cv::Mat xyz = core::backproject(depth, K, d, cfg.min_depth, cfg.max_depth);
    cv::Mat bgr;
    const bool at_model_size = inferred.image.defined() &&
                               inferred.image.size(2) == depth.rows &&
                               inferred.image.size(3) == depth.cols;
    if (publish_rgb_ && at_model_size) {
      // The colours of the image the network saw (the camera frame already resized to the
      // depth's size for it), rounded to 8 bits. Resizing the camera frame a second time for
      // them cost 9 ms at 1936x1216 (docs/speed.md).
      bgr = decimate(core::rgb_tensor_to_bgr8(inferred.image), d);
    } else if (publish_rgb_) {
      // Resized in the camera's own encoding first, then converted at the depth's size: the
      // same colours for 8-bit images (the resize works per channel), without converting
      // every pixel of a large camera.
      cv::Mat sized = image;
      if (image.size() != depth.size()) {
        const bool shrink = image.cols > depth.cols || image.rows > depth.rows;
        cv::resize(image, sized, depth.size(), 0, 0, shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
      }
      bgr = decimate(to_bgr8(sized, order), d);
    }
    CloudOptions options;
    options.voxel_leaf = cfg.voxel_leaf;
    std_msgs::Header cloud_header = header;
    bool ok = true;
    if (!target_frame_.empty() && target_frame_ != header.frame_id) {
      try {
        options.transform = tf2::transformToEigen(tf_buffer_->lookupTransform(
            target_frame_, header.frame_id, header.stamp, ros::Duration(tf_timeout_)));
        cloud_header.frame_id = target_frame_;
      } catch (const tf2::TransformException& e) {
        reject("no transform '" + header.frame_id + "' -> '" + target_frame_ +
                   "' for depth/points: " + e.what(),
               header);
        ok = false;
      }
    }
    if (ok) pub_points_.publish(make_cloud(cloud_header, xyz, bgr, options));
  }

  const double latency_ms = (ros::Time::now() - header.stamp).toSec() * 1e3;
  bool warn_withheld = false;
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.out;
  if (!metric) {
    ++stats_.withheld;
    warn_withheld = log_throttle_.should_log("withheld");
  }
  stats_.infer_ms_sum += infer_ms;
  stats_.latency_ms_sum += latency_ms;
  scale_ = scale;
  scale_valid_ = scale_valid;
  scale_note_ = note;
  fits_valid_ = fits_valid;
  fits_rejected_ = fits_rejected;
  if (warn_withheld)
    NODELET_WARN("%s", withheld_reason().c_str());
}

}  // namespace ros_layer
}  // namespace rcvc_depth
