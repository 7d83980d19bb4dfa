#include "rcvc_depth/core/infer/depth_pipeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <utility>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/nets/conv_kernels.h"

namespace rcvc_depth {
namespace core {

bool has_metric_scale(ScaleMode mode, bool card_metric, bool scale_valid) {
  return mode == ScaleMode::kFixed || (mode == ScaleMode::kNone && card_metric) ||
         (mode == ScaleMode::kCameraHeight && scale_valid);
}

std::string withheld_reason(ScaleMode mode, const std::string& model_name,
                            const std::string& last_fit) {
  if (mode == ScaleMode::kCameraHeight)
    return "camera_height: no valid ground fit yet, so no metric scale: depth/image and "
           "depth/points wait for one (last fit: " +
           last_fit + ")";
  return "model '" + model_name +
         "' gives relative depth (its card says not metric) and scale_mode is none: "
         "depth/image and depth/points (metres) are not published; set scale_mode to "
         "camera_height or fixed, or publish_relative: true for depth_relative/image";
}

std::string crop_error(const cv::Rect& crop, const cv::Size& size) {
  if (crop.area() <= 0 || (crop & cv::Rect(0, 0, size.width, size.height)) == crop) return "";
  return "crop " + std::to_string(crop.width) + "x" + std::to_string(crop.height) + "+" +
         std::to_string(crop.x) + "+" + std::to_string(crop.y) + " does not fit the image " +
         std::to_string(size.width) + "x" + std::to_string(size.height);
}

cv::Mat to_bgr8(const cv::Mat& image, ColorOrder order) {
  cv::Mat eight;
  if (image.depth() == CV_16U)
    image.convertTo(eight, CV_8U, 1.0 / 257.0);
  else
    eight = image;
  cv::Mat bgr;
  const bool is_bgr = order == ColorOrder::kBGR;
  switch (eight.channels()) {
    case 1:
      cv::cvtColor(eight, bgr, cv::COLOR_GRAY2BGR);
      break;
    case 3:
      if (is_bgr)
        bgr = eight.clone();
      else
        cv::cvtColor(eight, bgr, cv::COLOR_RGB2BGR);
      break;
    default:
      cv::cvtColor(eight, bgr, is_bgr ? cv::COLOR_BGRA2BGR : cv::COLOR_RGBA2BGR);
  }
  return bgr;
}

cv::Mat decimate_bgr8(const cv::Mat& image, int d) {
  if (d <= 1) return image;
  cv::Mat out(decimated_size(image.rows, d), decimated_size(image.cols, d), image.type());
  for (int i = 0; i < out.rows; ++i)
    for (int j = 0; j < out.cols; ++j) out.at<cv::Vec3b>(i, j) = image.at<cv::Vec3b>(i * d, j * d);
  return out;
}

DepthPipeline::DepthPipeline(std::shared_ptr<DepthModel> model, ScaleMode mode,
                             const GroundPlaneConfig& ground)
    : mode_(mode) {
  set_model(std::move(model));
  if (mode_ == ScaleMode::kCameraHeight)
    height_scale_ = std::make_unique<CameraHeightScale>(ground);
}

DepthPipeline::~DepthPipeline() = default;

void DepthPipeline::set_model(std::shared_ptr<DepthModel> model) {
  if (!model) throw std::invalid_argument("DepthPipeline: no model");
  model_ = std::move(model);
}

DepthFrame DepthPipeline::run(const cv::Mat& image, ColorOrder order,
                              const PinholeIntrinsics& camera, const DepthSettings& settings) {
  const std::string err = crop_error(settings.crop, image.size());
  if (!err.empty()) throw std::invalid_argument(err);
  DepthFrame f;
  f.camera = settings.crop.area() > 0 ? image(settings.crop) : image;
  f.order = order;

  const auto t0 = std::chrono::steady_clock::now();
  const int64_t sizes0 = PackedConv::sizes_met_on_this_thread();
  const DepthOutput inferred = model_->infer(f.camera, order, settings.output_input_size);
  f.sizes_met = PackedConv::sizes_met_on_this_thread() - sizes0;
  cv::Mat depth = tensor_to_mat(inferred.depth);
  if (settings.flip_confidence) f.confidence = flip_agreement(depth, f.camera, order, settings);
  f.infer_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (inferred.image.defined())
    f.network_input = std::make_shared<const at::Tensor>(inferred.image);
  f.K = crop_and_resize(camera, settings.crop, depth.cols, depth.rows);
  // A model trained for a reference focal length (card focal_reference): its depth for this
  // camera's fx / width (the cropped image's, which the network saw).
  const double focal_reference = model_->card().focal_reference;
  if (focal_reference > 0 && f.K.valid())
    depth *= focal_depth_factor(f.K.fx, double(f.K.width), focal_reference);

  if (mode_ == ScaleMode::kFixed) {
    f.scale = settings.scale_factor;
  } else if (mode_ == ScaleMode::kCameraHeight) {
    height_scale_->set_camera_height(settings.camera_height);
    const GroundFit fit = height_scale_->update(depth, f.K, f.camera);
    f.scale = height_scale_->scale();
    f.scale_valid = height_scale_->has_scale();
    f.fits_valid = height_scale_->valid_fits();
    f.fits_rejected = height_scale_->rejected_fits();
    if (!fit.valid) f.scale_note = fit.reason;
  }
  f.metric = has_metric_scale(mode_, model_->card().metric, f.scale_valid);
  if (!f.metric) f.withheld = withheld_reason(mode_, settings.model_name, f.scale_note);

  invalidate_out_of_range(depth, 0.0, 0.0);  // NaN for anything non-finite
  f.relative = depth;
  f.depth = f.scale != 1.0 ? cv::Mat(depth * f.scale) : depth;
  return f;
}

cv::Mat DepthPipeline::flip_agreement(const cv::Mat& depth, const cv::Mat& camera, ColorOrder order,
                                      const DepthSettings& settings) {
  cv::Mat flipped;
  cv::flip(camera, flipped, 1);
  cv::Mat other = tensor_to_mat(model_->infer(flipped, order, settings.output_input_size).depth);
  cv::flip(other, other, 1);
  cv::Mat conf(depth.size(), CV_32FC1);
  for (int v = 0; v < depth.rows; ++v) {
    const float* a = depth.ptr<float>(v);
    const float* b = other.ptr<float>(v);
    float* c = conf.ptr<float>(v);
    for (int u = 0; u < depth.cols; ++u) {
      const bool ok = std::isfinite(a[u]) && std::isfinite(b[u]) && a[u] > 0 && b[u] > 0;
      c[u] = ok ? std::min(a[u], b[u]) / std::max(a[u], b[u]) : std::nanf("");
    }
  }
  return conf;
}

void DepthPipeline::cloud(DepthFrame& f, const DepthSettings& settings) {
  const int d = std::max(1, settings.decimation);
  const bool by_confidence = settings.min_confidence > 0 && !f.confidence.empty();
  if (settings.edge_threshold > 0 || by_confidence) {
    cv::Mat depth = f.depth.clone();  // the published depth image keeps these points
    if (settings.edge_threshold > 0) invalidate_depth_edges(depth, settings.edge_threshold);
    if (by_confidence) {
      const float nan = std::nanf("");
      for (int v = 0; v < depth.rows; ++v) {
        const float* c = f.confidence.ptr<float>(v);
        float* z = depth.ptr<float>(v);
        for (int u = 0; u < depth.cols; ++u)
          if (!(c[u] >= settings.min_confidence)) z[u] = nan;  // NaN confidence too
      }
    }
    f.points = backproject(depth, f.K, d, settings.min_depth, settings.max_depth);
  } else {
    f.points = backproject(f.depth, f.K, d, settings.min_depth, settings.max_depth);
  }
  f.colors = cv::Mat();
  f.point_colors = cv::Mat();
  if (!settings.cloud_colors) return;
  const at::Tensor* input = f.network_input.get();
  if (input && input->defined() && input->size(2) == f.depth.rows &&
      input->size(3) == f.depth.cols) {
    // The colours of the image the network saw, rounded to 8 bits. Resizing the camera frame
    // a second time for them cost 9 ms at 1936x1216 (docs/speed.md).
    f.colors = rgb_tensor_to_bgr8(*input);
  } else {
    // Resized in the camera's own encoding first, then converted at the depth's size: the
    // same colours for 8-bit images (the resize works per channel), without converting
    // every pixel of a large camera.
    cv::Mat sized = f.camera;
    if (f.camera.size() != f.depth.size()) {
      const bool shrink = f.camera.cols > f.depth.cols || f.camera.rows > f.depth.rows;
      cv::resize(f.camera, sized, f.depth.size(), 0, 0, shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
    }
    f.colors = to_bgr8(sized, f.order);
  }
  f.point_colors = decimate_bgr8(f.colors, d);
}

cv::Mat DepthPipeline::color_view(const DepthFrame& frame, const DepthSettings& settings) {
  return colorize_inverse_depth(frame.depth, settings.view_min_depth, settings.view_max_depth,
                                settings.view_auto);
}

}  // namespace core
}  // namespace rcvc_depth
