// Monodepth2's depth decoder: U-Net upsampling with skips, reflection-padded 3x3 convs,
// ELU, nearest upsampling, sigmoid disparities at scales 0-3. Module names follow the
// state dict ("decoder.0.conv.conv.weight" ... "decoder.13.conv.weight").
#pragma once

#include <torch/torch.h>

#include <atomic>
#include <cstdint>
#include <vector>

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

// The disparity heads (3x3 convolutions to one channel) on the inference path. oneDNN blocks
// output channels by 16, so a one-channel head costs it the arithmetic of sixteen. This
// kernel reads the channels-last padded input directly (each kernel row of a pixel is
// 3 x C contiguous values, dotted with the weight's row in the same order), four pixels at a
// time, and is several times faster (docs/speed.md). It applies where the inference path's other
// convolutions take oneDNN (switches().onednn_inference, grad mode off, CPU float), to input
// channels a multiple of 8, on a CPU with AVX2 and FMA. Off: the heads go through PackedConv
// like every other convolution (the benchmarks' "before", the parity tests).
// (switches().one_channel_kernel, core/switches.h)
// Heads run by that kernel in this process (tests count them beside PackedConv's runs).
std::atomic<int64_t>& one_channel_kernel_runs();

// Reflection pad 1 + 3x3 convolution ("pad", "conv").
class Conv3x3Impl : public torch::nn::Module {
 public:
  Conv3x3Impl(int64_t in_channels, int64_t out_channels);
  torch::Tensor forward(const torch::Tensor& x);
  // The convolution alone, on an input already reflection-padded by 1, through
  // inference_conv2d; with the channels-last copy of the weight when there is one. A
  // one-channel head with that copy takes the one-channel kernel where it applies.
  torch::Tensor forward_padded(const torch::Tensor& padded);
  // On: keep a channels-last copy of the weight for forward_padded (not a parameter;
  // take it again after changing the weights). Off: drop it.
  void set_inference_weight(bool on);

 private:
  torch::nn::ReflectionPad2d pad_{nullptr};
  torch::nn::Conv2d conv_{nullptr};
  torch::Tensor weight_cl_;
  PackedConv packed_;  // prepacked forms of weight_cl_ (cleared when it is taken again)
};
TORCH_MODULE(Conv3x3);

// Conv3x3 + ELU ("conv", "nonlin").
class ConvBlockImpl : public torch::nn::Module {
 public:
  ConvBlockImpl(int64_t in_channels, int64_t out_channels);
  torch::Tensor forward(const torch::Tensor& x);
  // The convolution alone, on an input already reflection-padded by 1 (the caller
  // applies the ELU).
  torch::Tensor conv_padded(const torch::Tensor& padded);
  void set_inference_weight(bool on) { conv_->set_inference_weight(on); }

 private:
  Conv3x3 conv_{nullptr};
};
TORCH_MODULE(ConvBlock);

struct DepthDecoderOutput {
  // disp[s]: sigmoid disparity at 1/2^s of the input size, [B, 1, H/2^s, W/2^s];
  // undefined for scales not requested.
  std::vector<torch::Tensor> disp;
  // features[i]: decoder feature after upconv (i, 1), at 1/2^i of the input size,
  // with num_ch_dec()[i] channels (16, 32, 64, 128, 256). The DFA loss aligns these.
  std::vector<torch::Tensor> features;
};

class DepthDecoderImpl : public torch::nn::Module {
 public:
  explicit DepthDecoderImpl(std::vector<int64_t> num_ch_enc,
                            std::vector<int> scales = {0, 1, 2, 3});

  // features: the encoder's five feature maps.
  DepthDecoderOutput forward(const std::vector<torch::Tensor>& features);

  // The same outputs for inference (grad mode off; DepthModel uses it in eval mode):
  // every convolution on oneDNN (inference_conv2d), channels-last activations, and no separate
  // reflection-pad and concat copies: each convolution's input is built once in a padded buffer
  // (the upsampled map and the skip copied into its interior, then the one-pixel reflection
  // border), ELUs in place. Values equal forward()'s up to the convolutions' rounding (another
  // oneDNN kernel). features[i] come back in channels-last layout, disp[s] contiguous.
  DepthDecoderOutput forward_inference(const std::vector<torch::Tensor>& features);
  // Channels-last copies of the weights for forward_inference (DepthModel takes them when
  // it folds batch norm and drops them for training; forward_inference takes them itself
  // when there are none or the weights changed since: weights_stamp); off drops them.
  void set_inference_weights(bool on);

  // Sets every disparity head's bias so that an untrained decoder (whose convolution
  // terms average out) predicts the sigmoid value `sigmoid_value` in (0, 1) everywhere.
  void init_disparity_bias(double sigmoid_value);

  static const std::vector<int64_t>& num_ch_dec();
  const std::vector<int>& scales() const { return scales_; }

 private:
  std::vector<int64_t> num_ch_enc_;
  std::vector<int> scales_;
  std::vector<ConvBlock> upconv0_, upconv1_;  // indexed by i = 0..4
  std::vector<Conv3x3> dispconv_;             // indexed by scale 0..3 (null if unused)
  WeightsStamp inference_stamp_;              // the weights the channels-last copies are of
};
TORCH_MODULE(DepthDecoder);

}  // namespace core
}  // namespace rcvc_depth
