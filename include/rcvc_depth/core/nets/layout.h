// The memory layout a convolution's input takes on the training (unfolded) path.
// Measured here with Debian's LibTorch 1.13 (oneDNN, generic BLAS), batch 4, forward +
// backward (docs/speed.md, "Training step"): channels-last is 1.2-4.5x faster for every
// convolution of DepthNet, PoseNet and OffsetNet at 1/4 resolution and above (the
// decoder's 96 -> 32 at 160x48: 171 -> 38 ms; OffsetNet's deformable 1x1 over 576
// channels: 211 -> 24 ms; the 7x7 stems 2.3x), about equal at 1/16, and 2.5x slower at
// 1/32 (layer4's 512 -> 512 at 10x3: 15 -> 37 ms), which stays NCHW.
#pragma once

#include <torch/torch.h>

#include <atomic>
#include <cstdint>
#include <vector>

namespace rcvc_depth {
namespace core {

constexpr int64_t kChannelsLastMinPixels = 256;  // H * W from which channels-last wins

// Off: every training-path convolution input stays NCHW, as before the layouts were
// chosen (a parity test compares the two; the values differ by rounding only).
inline std::atomic<bool>& training_layouts_enabled() {
  static std::atomic<bool> on{true};
  return on;
}

inline torch::Tensor training_layout(const torch::Tensor& x) {
  if (x.dim() != 4 || !training_layouts_enabled()) return x;
  const bool cl = x.size(2) * x.size(3) >= kChannelsLastMinPixels;
  return x.contiguous(cl ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous);
}

// The inference path's convolutions (no autograd) go to oneDNN directly. LibTorch 1.13's
// own choice at batch 1 sends a 3x3 convolution whose input has at most 20480 elements
// (ResNet layer4 at 320x96: 512x3x10; the decoder's first 256-channel convolutions) to
// im2col + BLAS, measured at ~6 GFLOP/s here against ~270 on oneDNN (issue 15). Off: the
// plain conv2d (the benchmarks' "before", and the parity tests), and PoseNet, OffsetNet
// and a DepthModel never folded explicitly (a Trainer's) run their plain module forward
// on inference too, as before issue 15.
inline std::atomic<bool>& onednn_inference_enabled() {
  static std::atomic<bool> on{true};
  return on;
}

inline torch::Tensor inference_conv2d(const torch::Tensor& x, const torch::Tensor& weight,
                                      const torch::Tensor& bias, int64_t stride, int64_t padding) {
  if (onednn_inference_enabled() && x.dim() == 4 && x.device().is_cpu() &&
      x.scalar_type() == torch::kFloat && weight.scalar_type() == torch::kFloat &&
      !torch::GradMode::is_enabled() && at::hasMKLDNN()) {
    return at::mkldnn_convolution(x, weight, bias, {padding, padding}, {stride, stride}, {1, 1}, 1);
  }
  return torch::conv2d(x, weight, bias, stride, padding);
}

// Which values a module's weights hold: each parameter's and buffer's storage and version
// counter (bumped by every in-place change: an optimiser step, copy_, a checkpoint load,
// Trainer::restore). Copies derived from the weights for inference (folded batch norm,
// channels-last layouts) taken at one stamp are stale once the module's stamp differs.
// (Weights that are themselves inference tensors, made under c10::InferenceMode, have no
// version counter: only a new storage is seen.)
using WeightsStamp = std::vector<int64_t>;

inline WeightsStamp weights_stamp(const torch::nn::Module& m) {
  WeightsStamp s;
  auto add = [&s](const torch::Tensor& t) {
    s.push_back(static_cast<int64_t>(reinterpret_cast<intptr_t>(t.data_ptr())));
    s.push_back(t.is_inference() ? -1 : static_cast<int64_t>(t._version()));
  };
  for (const auto& p : m.parameters(true)) add(p);
  for (const auto& b : m.buffers(true)) add(b);
  return s;
}

// A convolution module's own weight and bias through inference_conv2d (square kernel,
// stride and padding, no dilation or groups: every convolution of these networks).
inline torch::Tensor inference_conv2d(const torch::Tensor& x, const torch::nn::Conv2d& conv) {
  const auto& o = conv->options;
  return inference_conv2d(x, conv->weight, conv->bias, o.stride()->at(0),
                          c10::get<torch::ExpandingArray<2>>(o.padding())->at(0));
}

}  // namespace core
}  // namespace rcvc_depth
