// DepthNet for inference and training: ResnetEncoder + DepthDecoder, an image of any
// size in, disparity and depth at the model's resolution (or the input's) out.
#pragma once

#include <torch/torch.h>

#include <opencv2/core.hpp>
#include <string>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/nets/depth_decoder.h"
#include "rcvc_depth/core/nets/resnet_encoder.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

enum class ColorOrder { kRGB, kBGR };

// How infer(const cv::Mat&, ...) and preprocess() bring an image to the model's size.
enum class Resize {
  // 8-bit, 16-bit or float: to float RGB in [0, 1], then OpenCV's INTER_AREA when
  // shrinking (INTER_LINEAR when enlarging). The faster one.
  kDefault,
  // Monodepth2's test_simple, for parity with Python Monodepth2: 8-bit images only; to
  // RGB (grey replicated, alpha dropped), Pillow's LANCZOS resize byte for byte
  // (core/infer/pil_resize.h), then / 255 as torchvision's ToTensor. Other pixel depths throw
  // std::invalid_argument.
  kMonodepth2,
};

// "default" / "monodepth2" (the tools' --preprocess); std::invalid_argument otherwise.
Resize parse_resize(const std::string& name);
const char* resize_name(Resize mode);

// The torch device called `name` ("cpu", "cuda", "cuda:1"); std::invalid_argument naming
// it when it is none. A CUDA device without CUDA gives the CPU, and `note` says so.
torch::Device parse_device(const std::string& name, std::string* note = nullptr);

struct DepthOutput {
  torch::Tensor disp;   // sigmoid disparity, [B, 1, h, w]
  torch::Tensor depth;  // depth_scale * disp_to_depth(disp), [B, 1, h, w]
  // infer(cv::Mat): the image the network saw, [1, 3, h, w] RGB in [0, 1] at the model's
  // size (the camera frame preprocessed); undefined from infer(tensor).
  torch::Tensor image;
};

class DepthModel {
 public:
  // Randomly initialised networks for `card` (training starts here).
  explicit DepthModel(const ModelCard& card, torch::Device device = torch::kCPU);

  // Loads the "encoder" and "depth" networks of a checkpoint, switches to eval mode
  // and folds batch norm for inference. Throws CheckpointError naming the file.
  static DepthModel load(const std::string& path, torch::Device device = torch::kCPU);

  // Saves encoder + depth decoder (and the card) atomically.
  void save(const std::string& path, bool fp16 = false) const;

  // images: [B, 3, H, W] float RGB in [0, 1], any H x W (resized to the model size).
  // resize_to_input: outputs at H x W instead of the model size.
  DepthOutput infer(const torch::Tensor& images, bool resize_to_input = false);

  // An 8-bit (1, 3 or 4 channel), 16-bit (scaled by 1/65535) or float ([0, 1]) image,
  // brought to the model's size as resize_mode() says (Resize::kMonodepth2: 8-bit only).
  // resize_to_input: the disparity bilinearly (align_corners false) back to the image's
  // size, then the depth of it (as Monodepth2's test_simple does with F.interpolate).
  DepthOutput infer(const cv::Mat& image, ColorOrder order, bool resize_to_input = false);

  // Converts an image to the network's input: [1, 3, height, width] float RGB in [0, 1],
  // resized as resize_mode() says.
  torch::Tensor preprocess(const cv::Mat& image, ColorOrder order) const;

  // The preprocessing of images (cv::Mat) to the model's size; Resize::kDefault unless set.
  void set_resize_mode(Resize mode) { resize_mode_ = mode; }
  Resize resize_mode() const { return resize_mode_; }

  // Encoder + decoder forward at whatever size `images` has (a multiple of 32).
  // In eval mode with grad mode off (c10::InferenceMode or torch::NoGradGuard), folded
  // or not (a model never folded, a Trainer's, only while switches().onednn_inference),
  // it takes the inference fast path (ResnetEncoder/DepthDecoder::forward_inference:
  // folded batch norm, retaken whenever the weights changed; oneDNN convolutions,
  // channels-last, in-place activations, fused pad/upsample/concat; docs/speed.md):
  // the same values up to convolution rounding (~1e-6), features[i] in channels-last
  // layout. Otherwise (training, autograd) the plain module forward.
  DepthDecoderOutput forward(const torch::Tensor& images);

  // Depth from a disparity with this model's range and scale.
  torch::Tensor depth_from_disp(const torch::Tensor& disp) const;

  // Folds batch norm into the encoder's convolutions (eval mode only); the folded copy
  // is retaken by itself after the weights change; train(true) drops it.
  void fold_batch_norm();
  // Off: the folded forward without the fast path (the figures' "before"); refolds.
  void set_fast_inference(bool on);
  bool fast_inference() const { return fast_inference_; }
  void eval();
  void train(bool on = true);
  void to(torch::Device device);

  int64_t num_parameters() const;
  const ModelCard& card() const { return card_; }
  torch::Device device() const { return device_; }
  ResnetEncoder& encoder() { return encoder_; }
  DepthDecoder& decoder() { return decoder_; }

 private:
  ModelCard card_;
  torch::Device device_;
  ResnetEncoder encoder_{nullptr};
  DepthDecoder decoder_{nullptr};
  bool folded_ = false;
  bool fast_inference_ = true;
  Resize resize_mode_ = Resize::kDefault;
};

}  // namespace core
}  // namespace rcvc_depth
