// The process-wide switches of the computation, in one registry: each turns on a faster
// path, and its "off" is the reference path (the parity tests and the benchmarks' "before"
// rows compare the two). All on by default, forced_conv_kernel -1 (chosen). Atomics: set
// them before the work they change starts (tests, benchmarks, RCVC_CONV_KERNEL).
#pragma once

#include <atomic>

namespace rcvc_depth {
namespace core {

struct Switches {
  // Training-path convolution inputs in the layout that is faster for their size
  // (nets/conv_kernels.h); off: all NCHW.
  std::atomic<bool> training_layouts{true};
  // Inference convolutions (no autograd) straight to oneDNN; off: plain conv2d, and PoseNet
  // / OffsetNet / an unfolded DepthModel run their module forward.
  std::atomic<bool> onednn_inference{true};
  // Inference convolutions prepacked once per input size (PackedConv); off: one
  // at::mkldnn_convolution call each.
  std::atomic<bool> prepacked_inference{true};
  // PackedConv times its kernels on the first input of a size and keeps the fastest; off:
  // always the prepacked one.
  std::atomic<bool> measured_kernel_choice{true};
  // oneDNN's Winograd convolution as a candidate for 3x3 stride-1 layers (AVX-512 CPUs).
  std::atomic<bool> winograd_inference{true};
  // -1: chosen as above; a ConvKernel value forces that kernel wherever it applies (tests).
  std::atomic<int> forced_conv_kernel{-1};
  // The frames of an adaptation window or a training snippet share one forward of each
  // network; off: one forward a frame.
  std::atomic<bool> shared_forwards{true};
  // The disparity heads by their own AVX2 + FMA one-channel kernel (nets/depth_decoder.h);
  // off: PackedConv.
  std::atomic<bool> one_channel_kernel{true};
  // Deformable convolution without autograd in one pass of sampled columns
  // (nets/deform_conv.h); off: the composite of ATen ops.
  std::atomic<bool> direct_deform{true};
  // The reprojection error in one pass where no gradient is needed (losses/photometric.h);
  // off: the composite.
  std::atomic<bool> one_pass_reprojection{true};
};

// The process's switches.
Switches& switches();

}  // namespace core
}  // namespace rcvc_depth
