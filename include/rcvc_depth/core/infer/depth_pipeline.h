// The depth of one camera frame, the product's rules without ROS: the crop, inference, the
// metric scale (none / fixed / camera_height ground fit), when depth is metres and why not,
// the relative depth, invalid depth as NaN, and the cloud (back-projection, decimation and
// the colours it is painted with). The depth nodelet converts messages around it.
// LibTorch stays out of this header (DepthModel, ColorOrder: core/infer/depth_model.h).
#pragma once

#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "rcvc_depth/core/geometry/camera_height_scale.h"
#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/geometry/pinhole.h"

namespace at {
class Tensor;
}  // namespace at

namespace rcvc_depth {
namespace core {

class DepthModel;       // core/infer/depth_model.h
enum class ColorOrder;  // core/infer/depth_model.h

// Where metres come from (the nodelet's ~scale_mode): the model card (none), the user's
// scale_factor (fixed), or camera_height / the fitted height of the ground (camera_height).
enum class ScaleMode { kNone, kFixed, kCameraHeight };

// Whether depth is in metres (REP 118): the scale is fixed, the card of a model under
// kNone says metric, or the ground fit of kCameraHeight found a scale (`scale_valid`).
bool has_metric_scale(ScaleMode mode, bool card_metric, bool scale_valid);

// Why depth is not metres under `mode`: names the model (`model_name`) under kNone, the last
// ground fit's reason (`last_fit`) under kCameraHeight.
std::string withheld_reason(ScaleMode mode, const std::string& model_name,
                            const std::string& last_fit);

// "" when `crop` (empty: the whole image) lies inside an image of `size`, else the reason.
std::string crop_error(const cv::Rect& crop, const cv::Size& size);

// A bgr8 copy of an 8- or 16-bit (scaled by 1/257) 1, 3 or 4 channel image in `order`
// (grey replicated, alpha dropped): the colours of the cloud.
cv::Mat to_bgr8(const cv::Mat& image, ColorOrder order);

// Pixel (i * d, j * d) of an 8-bit 3-channel image at row i, column j: the grid of
// backproject(depth, K, d). d <= 1: `image` itself.
cv::Mat decimate_bgr8(const cv::Mat& image, int d);

// What may change from frame to frame (the nodelet: its parameters and dynamic_reconfigure).
struct DepthSettings {
  cv::Rect crop;                   // of the camera image; empty: the whole image
  bool output_input_size = false;  // depth at the cropped camera's size, not the model's
  double scale_factor = 1.0;       // ScaleMode::kFixed: metres per model unit
  double camera_height = 1.65;     // ScaleMode::kCameraHeight: metres above the road
  int decimation = 1;              // of the cloud: every n-th pixel in u and v
  double min_depth = 0.0;          // of the cloud: nearer points are NaN (<= 0: no bound)
  double max_depth = 0.0;          // of the cloud: farther points are NaN (<= 0: no bound)
  // Of the cloud: points at depth discontinuities are NaN (invalidate_depth_edges: a
  // neighbour's depth differs by more than this fraction; <= 0: off).
  double edge_threshold = 0.0;
  // A per-pixel confidence from a second inference on the horizontally flipped image (twice
  // the inference time): min(d, d') / max(d, d') of the depth d and the flipped image's
  // depth d' flipped back, in (0, 1]: 1 where both agree, 0.5 where one is twice the other.
  bool flip_confidence = false;
  // Of the cloud, with flip_confidence: points whose confidence is below this become NaN
  // (<= 0: none dropped; without flip_confidence it has no effect).
  double min_confidence = 0.0;
  bool cloud_colors = true;        // paint the cloud (the nodelet's ~publish_rgb)
  // The colour view of inverse depth (colorize_inverse_depth).
  double view_min_depth = 1.0, view_max_depth = 50.0;
  bool view_auto = true;
  std::string model_name;  // names the model in withheld reasons
};

struct DepthFrame {
  // The model's depth (CV_32FC1, at the model's size or the cropped camera's), NaN where it
  // is not finite or <= 0: before scaling.
  cv::Mat relative;
  // relative * scale (the same data when the scale is 1): metres when `metric`.
  cv::Mat depth;
  // With flip_confidence: CV_32FC1 in (0, 1] at the depth's size (NaN where either depth
  // is); otherwise empty.
  cv::Mat confidence;
  bool metric = false;
  std::string withheld;  // why depth is not metres ("" when it is)
  double scale = 1.0;
  bool scale_valid = true;  // kCameraHeight: a valid ground fit so far
  std::string scale_note;   // kCameraHeight: why this frame's ground fit failed ("" when valid)
  long fits_valid = 0, fits_rejected = 0;  // kCameraHeight: ground fits so far
  PinholeIntrinsics K;                     // of `depth`: the camera's, cropped and resized
  double infer_ms = 0.0;                   // inference and its copy to `relative`
  int64_t sizes_met = 0;                   // convolution sizes the inference met first
  // DepthPipeline::cloud():
  cv::Mat points;        // CV_32FC3 backproject(depth, K, decimation, min_depth, max_depth),
                         // NaN at the depth's edges with edge_threshold and below
                         // min_confidence
  cv::Mat colors;        // bgr8 at the depth's size (empty without cloud_colors)
  cv::Mat point_colors;  // bgr8, one per point: `colors` decimated as `points`
  // What cloud() paints with: the cropped camera image (a view of the caller's image: valid
  // while it is) and the image the network saw ([1, 3, h, w] RGB in [0, 1]).
  cv::Mat camera;
  ColorOrder order{};
  std::shared_ptr<const at::Tensor> network_input;
};

class DepthPipeline {
 public:
  // `ground`: the ground fit of ScaleMode::kCameraHeight (its camera_height comes from the
  // settings of each frame). Throws std::invalid_argument without a model.
  DepthPipeline(std::shared_ptr<DepthModel> model, ScaleMode mode,
                const GroundPlaneConfig& ground = GroundPlaneConfig());
  ~DepthPipeline();

  // The weights for the next frames (the ground fit's state is kept).
  void set_model(std::shared_ptr<DepthModel> model);
  const std::shared_ptr<DepthModel>& model() const { return model_; }
  ScaleMode scale_mode() const { return mode_; }

  // Depth of `image` (what DepthModel::infer(cv::Mat) takes) with the intrinsics `camera`
  // of the whole image: cropped, inferred, scaled, gated. Throws std::invalid_argument
  // when the crop does not fit (crop_error), and what inference throws.
  DepthFrame run(const cv::Mat& image, ColorOrder order, const PinholeIntrinsics& camera,
                 const DepthSettings& settings);

  // Fills frame.points, .colors and .point_colors. The colours: the network's input where
  // the depth is at the model's size (the camera frame already resized for it, rounded to
  // 8 bits), otherwise the cropped camera image resized to the depth's size (INTER_AREA
  // when shrinking, INTER_LINEAR otherwise) in its own encoding, then to bgr8.
  static void cloud(DepthFrame& frame, const DepthSettings& settings);

  // A bgr8 view of frame.depth's inverse (in any unit).
  static cv::Mat color_view(const DepthFrame& frame, const DepthSettings& settings);

 private:
  // DepthSettings::flip_confidence: the agreement of `depth` with the depth of the
  // horizontally flipped `camera`, flipped back.
  cv::Mat flip_agreement(const cv::Mat& depth, const cv::Mat& camera, ColorOrder order,
                         const DepthSettings& settings);

  std::shared_ptr<DepthModel> model_;
  ScaleMode mode_;
  std::unique_ptr<CameraHeightScale> height_scale_;  // kCameraHeight only
};

}  // namespace core
}  // namespace rcvc_depth
