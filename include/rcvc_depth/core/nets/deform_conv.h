// Deformable convolution v1 (DCN, no modulation mask) built from differentiable LibTorch
// ops, so autograd gives gradients for input, offset, weight and bias. Semantics are those
// of torchvision.ops.deform_conv2d (checked against it in test/core/test_deform_conv.cpp).
// The paper's DFA loss reuses one such layer (f_dc) with the same offsets on two feature maps.
#pragma once

#include <torch/torch.h>

#include <atomic>

#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

// input [B, C, H, W], offset [B, 2*G*kh*kw, Ho, Wo], weight [O, C, kh, kw], bias [O] or
// undefined. G (deformable groups) = offset.size(1) / (2*kh*kw); channel c uses group
// g = c / (C/G). For kernel tap (i, j) of group g at output (y, x) the sample point is
//   py = y*stride - padding + i*dilation + offset[b, 2*(g*kh*kw + i*kw + j),     y, x]
//   px = x*stride - padding + j*dilation + offset[b, 2*(g*kh*kw + i*kw + j) + 1, y, x]
// read bilinearly with zeros outside the image (0 when py <= -1, py >= H, px <= -1 or
// px >= W; otherwise each of the four corners counts only if inside). At integer points the
// offset gradient is the one-sided one of the cell [floor(p), floor(p) + 1], as torchvision's.
// Ho, Wo are torch::conv2d's output size. Float or double; tested on CPU. Cost: one
// grid_sample into the sampled [B, C*kh*kw, Ho, Wo] matrix and a 1x1 convolution; with
// backward the peak is about 4x that matrix. Where no gradient is needed (grad mode off,
// or no argument requiring one) on CPU, the sampled matrix is built in one pass instead
// (each sample point's corners and weights once for its group's channels) and multiplied
// with the weight; the result then has channels-last memory. switches().direct_deform
// off gives the grid_sample path everywhere (the tests' and benches' reference).
torch::Tensor deform_conv2d(const torch::Tensor& input, const torch::Tensor& offset,
                            const torch::Tensor& weight, const torch::Tensor& bias,
                            int64_t stride = 1, int64_t padding = 1, int64_t dilation = 1);

struct DeformConv2dOptions {
  DeformConv2dOptions(int64_t in_channels, int64_t out_channels)
      : in_channels_(in_channels), out_channels_(out_channels) {}
  TORCH_ARG(int64_t, in_channels);
  TORCH_ARG(int64_t, out_channels);
  TORCH_ARG(int64_t, kernel_size) = 3;
  TORCH_ARG(int64_t, stride) = 1;
  TORCH_ARG(int64_t, padding) = 1;
  TORCH_ARG(int64_t, dilation) = 1;
};

// Parameters "weight" [O, C, k, k] and "bias" [O], initialised like torch::nn::Conv2d
// (kaiming-uniform with a = sqrt(5), bias uniform in +-1/sqrt(C*k*k)).
class DeformConv2dImpl : public torch::nn::Module {
 public:
  explicit DeformConv2dImpl(const DeformConv2dOptions& options);

  // input: any [B, in_channels, H, W]; offset: [B, offset_channels(G), Ho, Wo].
  torch::Tensor forward(const torch::Tensor& input, const torch::Tensor& offset);

  void reset_parameters();
  // Channels of the offset map for `deformable_groups` groups: 2 * G * k * k.
  int64_t offset_channels(int64_t deformable_groups = 1) const;
  const DeformConv2dOptions& options() const { return options_; }

  torch::Tensor weight, bias;

 private:
  DeformConv2dOptions options_;
};
TORCH_MODULE(DeformConv2d);

}  // namespace core
}  // namespace rcvc_depth
