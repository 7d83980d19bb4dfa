// ResNet 18/34/50 encoder with Monodepth2's state-dict layout ("encoder.conv1.weight",
// "encoder.layer1.0.bn1.running_mean", ...). Returns the five feature maps.
#pragma once

#include <torch/torch.h>

#include <vector>

#include "rcvc_depth/core/nets/conv_kernels.h"

namespace rcvc_depth {
namespace core {

// Weight and bias of a convolution with its batch norm folded in (inference only).
struct FoldedConv {
  torch::Tensor weight;
  torch::Tensor bias;
  int64_t stride = 1;
  int64_t padding = 0;
  // Its prepacked oneDNN forms (per input size; cleared by every refold).
  mutable PackedConv packed;
};

// channels_last: the folded weight in channels-last layout, for the inference fast path
// (oneDNN then runs the convolution on channels-last tensors without reordering them).
FoldedConv fold_conv_bn(const torch::nn::Conv2d& conv, const torch::nn::BatchNorm2d& bn,
                        bool channels_last = false);
// The same into `f`, writing its weight tensor in place when it has the shape and layout.
void refold_conv_bn(const torch::nn::Conv2d& conv, const torch::nn::BatchNorm2d& bn,
                    bool channels_last, FoldedConv* f);
// The folded convolution on x (inference: prepacked when it applies), ReLU'd when `relu`.
torch::Tensor apply_folded(const FoldedConv& f, const torch::Tensor& x, bool relu = false);

namespace detail {

// torchvision's BasicBlock (two 3x3 convs) or Bottleneck (1x1, 3x3, 1x1; stride on the 3x3).
class ResidualBlockImpl : public torch::nn::Module {
 public:
  ResidualBlockImpl(int64_t inplanes, int64_t planes, int64_t stride, bool bottleneck);
  // The module forward (convolutions and batch norm, never the folded weights).
  torch::Tensor forward(torch::Tensor x);
  // Folded weights only, no autograd (grad mode off): ReLU and the residual sum in place.
  torch::Tensor forward_inference(const torch::Tensor& x);
  void fold_batch_norm(bool channels_last = false);
  void clear_folded();

 private:
  std::vector<torch::nn::Conv2d> convs_;
  std::vector<torch::nn::BatchNorm2d> bns_;
  torch::nn::Conv2d down_conv_{nullptr};
  torch::nn::BatchNorm2d down_bn_{nullptr};
  std::vector<FoldedConv> folded_;  // convs_ then the downsample, when folded
};
TORCH_MODULE(ResidualBlock);

// torchvision ResNet without its classifier: conv1, bn1, relu, maxpool, layer1..4.
class ResNetImpl : public torch::nn::Module {
 public:
  ResNetImpl(int num_layers, int64_t in_channels);
  // The module forward; after fold_batch_norm, in eval mode with grad mode off,
  // forward_inference instead.
  std::vector<torch::Tensor> forward(torch::Tensor x);
  // Folded weights (taken here when there are none, retaken when the parameters or
  // buffers changed since: weights_stamp), in-place activations. Grad mode off.
  std::vector<torch::Tensor> forward_inference(const torch::Tensor& x);
  // Folds and has forward() use the folded weights (eval mode, grad mode off).
  void fold_batch_norm(bool channels_last = false);
  // Folds when not folded or when the weights changed since the last fold (then in the
  // last fold's layout); forward() keeps the module forward unless folded explicitly.
  void ensure_folded(bool channels_last);
  void clear_folded();
  bool folded() const { return !folded_stem_.empty(); }

 private:
  void fold(bool channels_last);

  torch::nn::Conv2d conv1_{nullptr};
  torch::nn::BatchNorm2d bn1_{nullptr};
  std::vector<torch::nn::Sequential> layers_;
  std::vector<ResidualBlock> blocks_;
  std::vector<FoldedConv> folded_stem_;
  WeightsStamp folded_stamp_;  // the weights folded_stem_ and the blocks' folds are from
  bool folded_channels_last_ = false;
  bool fold_explicit_ = false;  // fold_batch_norm (not only ensure_folded) was called
};
TORCH_MODULE(ResNet);

}  // namespace detail

class ResnetEncoderImpl : public torch::nn::Module {
 public:
  // num_layers: 18, 34 or 50; num_input_images: 1 (depth) or 2 (pose, 6 channels).
  explicit ResnetEncoderImpl(int num_layers = 18, int num_input_images = 1);

  // image: [B, 3 * num_input_images, H, W] in [0, 1]; normalised as (x - 0.45) / 0.225.
  // Returns features at 1/2, 1/4, 1/8, 1/16, 1/32 of the input size.
  std::vector<torch::Tensor> forward(const torch::Tensor& image);

  // Channels of the five features: 64, 64, 128, 256, 512 (x4 after the first for R50).
  const std::vector<int64_t>& num_ch_enc() const { return num_ch_enc_; }
  int num_layers() const { return num_layers_; }

  // The inference fast path (DepthModel and PoseNet use it in eval mode, grad mode
  // off): folded weights, channels-last activations, every convolution on oneDNN
  // (inference_conv2d), ReLU and residual sums in place. Folds batch norm itself
  // (channels-last weights) when not folded, and again whenever the parameters or
  // buffers changed since (an optimiser step, a load: weights_stamp); after a
  // fold_batch_norm(false) it keeps that layout (each convolution then converts its
  // weight on every call). The features come back in channels-last layout (the same
  // values; torch::Tensor ops treat them like any other tensor).
  std::vector<torch::Tensor> forward_inference(const torch::Tensor& image);

  // Folds every batch norm into its convolution (used in eval mode only; the
  // parameters stay untouched so the state dict is unchanged); forward() then takes
  // the folded weights too, in eval mode with grad mode off (the module forward
  // otherwise: training never sees them). channels_last: keep the folded weights in
  // that layout, for forward_inference.
  void fold_batch_norm(bool channels_last = false);
  void clear_folded();
  bool folded() const { return encoder_->folded(); }

 private:
  int num_layers_;
  std::vector<int64_t> num_ch_enc_;
  detail::ResNet encoder_{nullptr};
};
TORCH_MODULE(ResnetEncoder);

}  // namespace core
}  // namespace rcvc_depth
