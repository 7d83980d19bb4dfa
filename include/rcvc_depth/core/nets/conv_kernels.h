// The convolution kernels: the memory layout a convolution's input takes on the training
// (unfolded) path (channels-last at 1/4 resolution and above, NCHW at 1/32, where each is
// faster: docs/speed.md, "Training step"), and the inference path's kernels chosen per
// layer shape and input size by timing (PackedConv: prepacked oneDNN, one oneDNN call,
// oneDNN's Winograd where it exists), with the process-wide switches that name them.
#pragma once

#include <torch/torch.h>

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <vector>

#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

constexpr int64_t kChannelsLastMinPixels = 256;  // H * W from which channels-last wins

// Off: every training-path convolution input stays NCHW, as before the layouts were
// chosen (a parity test compares the two; the values differ by rounding only).
// (switches().training_layouts, core/switches.h)

inline torch::Tensor training_layout(const torch::Tensor& x) {
  if (x.dim() != 4 || !switches().training_layouts) return x;
  const bool cl = x.size(2) * x.size(3) >= kChannelsLastMinPixels;
  return x.contiguous(cl ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous);
}

// The inference path's convolutions (no autograd) go to oneDNN directly. LibTorch 1.13's
// own choice at batch 1 sends a 3x3 convolution whose input has at most 20480 elements
// (ResNet layer4 at 320x96: 512x3x10; the decoder's first 256-channel convolutions) to
// im2col + BLAS, several times slower than oneDNN (docs/speed.md). Off: the
// plain conv2d (the benchmarks' "before", and the parity tests), and PoseNet, OffsetNet
// and a DepthModel never folded explicitly (a Trainer's) run their plain module forward
// on inference too.
// (switches().onednn_inference, core/switches.h)

inline torch::Tensor inference_conv2d(const torch::Tensor& x, const torch::Tensor& weight,
                                      const torch::Tensor& bias, int64_t stride, int64_t padding) {
  if (switches().onednn_inference && x.dim() == 4 && x.device().is_cpu() &&
      x.scalar_type() == torch::kFloat && weight.scalar_type() == torch::kFloat &&
      !torch::GradMode::is_enabled() && at::hasMKLDNN()) {
    return at::mkldnn_convolution(x, weight, bias, {padding, padding}, {stride, stride}, {1, 1}, 1);
  }
  return torch::conv2d(x, weight, bias, stride, padding);
}

// Prepacked oneDNN convolutions: each call of at::mkldnn_convolution reorders its
// dense weight into oneDNN's blocked layout and creates the primitive again. At batch 1 on
// small maps that dominates (layer4's 512 -> 512 3x3 at 3x10, a 9.4 MB weight: the reorder
// costs more than the arithmetic). LibTorch's mkldnn_prepacked::conv2d_prepack reorders the
// weight once for an input size and keeps the primitive; conv2d_run then runs it on a dense
// (channels-last) input and returns a dense tensor, optionally with the ReLU fused. On large
// maps it can be the slower one (it reorders the activations to and from its own blocked
// layout), so the kernel is chosen per convolution and input size (PackedConv). Off: every
// inference convolution is one at::mkldnn_convolution call, as before (benchmarks' "before").
// (switches().prepacked_inference, core/switches.h)

// On (the default): PackedConv times its kernels on the first input of a size and keeps the
// fastest. Off: always the prepacked one (tests that count it).
// (switches().measured_kernel_choice, core/switches.h)

// A third kernel for 3x3 stride-1 convolutions: oneDNN's Winograd convolution (F(2x2, 3x3) or
// F(4x4, 3x3): 2.25-4x fewer multiplications), called through oneDNN's own API (libdnnl, the
// library LibTorch's oneDNN calls run on; LibTorch itself only asks oneDNN for the direct
// algorithm). oneDNN 2.6 implements it on AVX-512 CPUs only; elsewhere, and in a build
// without oneDNN's headers, it is never a candidate. Its outputs differ from the direct
// kernels' by rounding (measured ~1e-6 of the output range per convolution). On (the
// default): a candidate of the measured choice. Off: not (the benchmarks' "before").
// (switches().winograd_inference, core/switches.h)

// PackedConv's kernels.
enum class ConvKernel : int { kPrepacked = 0, kOneCall = 1, kWinograd = 2 };

// Tests: -1 (the default) chooses as above; a ConvKernel value forces that kernel wherever
// it applies (kWinograd elsewhere: the prepacked one), neither reading nor writing the
// process's choices.
// (switches().forced_conv_kernel, core/switches.h)

// One convolution's inference kernels, per input size met (at most kMaxSizes; the oldest goes
// first): which of the kernels (prepacked, one oneDNN call, Winograd where oneDNN offers it)
// is fastest at that size (timed on the first input of that layer shape and size in the
// process: the best of 2 runs of each after one untimed, the outputs equal to rounding; later
// PackedConvs of the same shape take that choice) and, where that is the prepacked or the
// Winograd one, its pack. The weight a pack was made from is remembered by storage
// and version counter: a changed weight (an optimiser step, a refold in place) repacks,
// keeping the choices. Weights that are inference tensors have no version counter: whoever rewrites
// them in place calls clear(). run() may be called from several threads at once (one lock
// guards the bookkeeping; the convolutions run outside it).
class PackedConv {
 public:
  static constexpr size_t kMaxSizes = 4;

  // conv2d(x, weight, bias, stride, padding) (ReLU'd when `relu`) for inference: x a 4-d CPU
  // float tensor, grad mode off. nullopt when neither kernel applies (prepacking off, another
  // device or type, grad mode on, a LibTorch without the ops): the caller convolves itself.
  c10::optional<torch::Tensor> run(const torch::Tensor& x, const torch::Tensor& weight,
                                   const torch::Tensor& bias, int64_t stride, int64_t padding,
                                   bool relu);
  // Drops the packs (after the weights were rewritten in place); the choices stay.
  void clear();

  // Convolutions run by each kernel through any PackedConv of this process (tests count them).
  static std::atomic<int64_t>& runs();           // prepacked
  static std::atomic<int64_t>& unpacked_runs();  // one at::mkldnn_convolution call
  static std::atomic<int64_t>& winograd_runs();  // oneDNN's Winograd convolution
  // All three.
  static int64_t all_runs() { return runs() + unpacked_runs() + winograd_runs(); }
  // Whether oneDNN offers its Winograd convolution for this layer shape and input size on
  // this CPU (false without oneDNN's headers at build time, or switches().winograd_inference
  // off).
  static bool winograd_available(const std::array<int64_t, 4>& weight,
                                 const std::array<int64_t, 4>& size, int64_t stride,
                                 int64_t padding, bool bias);
  // First inputs of a size met by any PackedConv of this process: each made a pack (where
  // the choice is the prepacked kernel) and, for a layer shape and size no PackedConv had
  // met before, timed both kernels (kernel_timings()), several forwards' worth of a layer.
  static std::atomic<int64_t>& sizes_met();
  // The same, met by PackedConvs on the calling thread only (an inference thread's own
  // first-frame costs, apart from other threads' networks in the process).
  static int64_t sizes_met_on_this_thread();
  // Kernel choices timed in this process. A choice is kept per layer shape (weight sizes,
  // stride, padding, bias, fused ReLU) and input size for the whole process, so a second
  // model of the same architecture (an adapted copy handed over, a reloaded checkpoint)
  // reuses it and only packs its weights.
  static std::atomic<int64_t>& kernel_timings();

 private:
  struct Entry {
    std::array<int64_t, 4> size;
    ConvKernel kernel = ConvKernel::kPrepacked;
    c10::IValue context;             // the pack (None until made, or another kernel)
    std::shared_ptr<void> winograd;  // the Winograd primitive and weights (layout.cpp)
  };
  std::vector<Entry> entries_;
  const void* weight_ptr_ = nullptr;
  int64_t weight_version_ = -2;
  const void* bias_ptr_ = nullptr;
  bool relu_ = false;
};

// inference_conv2d through `packed` when it applies (then ReLU'd when `relu`), else
// inference_conv2d and an in-place ReLU.
inline torch::Tensor inference_conv2d(const torch::Tensor& x, const torch::Tensor& weight,
                                      const torch::Tensor& bias, int64_t stride, int64_t padding,
                                      PackedConv* packed, bool relu) {
  if (packed != nullptr && switches().onednn_inference) {
    if (auto y = packed->run(x, weight, bias, stride, padding, relu)) return *y;
  }
  torch::Tensor y = inference_conv2d(x, weight, bias, stride, padding);
  return relu ? y.relu_() : y;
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

// The frames of an adaptation window or a training snippet may share one forward of each
// network (compute_objective, PoseNet::transforms, OffsetNet::dfa_losses). Off: every
// frame through its own forward, as before (the parity test's and bench_adaptation's
// reference).
// (switches().shared_forwards, core/switches.h)

// True when shared forwards are on and no batch norm in m normalises by its batch's
// statistics (eval mode, or frozen in training: Trainer's freeze_batch_norm). Each
// frame's output is then the same alone or beside other frames in one batch.
inline bool frames_independent(const torch::nn::Module& m) {
  if (!switches().shared_forwards) return false;
  auto follows_batch = [](const torch::nn::Module& x) {
    return x.is_training() && x.as<torch::nn::BatchNorm2d>() != nullptr;
  };
  if (follows_batch(m)) return false;
  for (const auto& sub : m.modules(/*include_self=*/false)) {
    if (follows_batch(*sub)) return false;
  }
  return true;
}

// A convolution module's own weight and bias through inference_conv2d (square kernel,
// stride and padding, no dilation or groups: every convolution of these networks).
inline torch::Tensor inference_conv2d(const torch::Tensor& x, const torch::nn::Conv2d& conv,
                                      PackedConv* packed = nullptr, bool relu = false) {
  const auto& o = conv->options;
  return inference_conv2d(x, conv->weight, conv->bias, o.stride()->at(0),
                          c10::get<torch::ExpandingArray<2>>(o.padding())->at(0), packed, relu);
}

}  // namespace core
}  // namespace rcvc_depth
