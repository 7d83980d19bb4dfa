// The Monodepth2 baseline losses (paper Eqs. for L_ph and L_sm): SSIM + L1 photometric
// error, per-pixel minimum over source frames, auto-masking with the identity
// reprojection, edge-aware smoothness on mean-normalised disparity, and warping.
#pragma once

#include <torch/torch.h>

#include <atomic>
#include <vector>

namespace rcvc_depth {
namespace core {

// Monodepth2's constants.
constexpr double kSsimWeight = 0.85;
constexpr double kSsimC1 = 0.01 * 0.01;
constexpr double kSsimC2 = 0.03 * 0.03;

// Per-pixel (1 - SSIM) / 2 in [0, 1] over 3x3 reflection-padded windows, [B, C, H, W].
torch::Tensor ssim(const torch::Tensor& x, const torch::Tensor& y);

// 0.85 * (1 - SSIM) / 2 + 0.15 * |pred - target|, averaged over channels: [B, 1, H, W].
// Where no gradient has to reach either input (grad mode off, or neither requires it:
// the consistency, the identity reprojection), CPU float, H and W >= 2: in one pass over
// the pixels (the composite's values to float rounding) unless switched off here.
torch::Tensor reprojection_loss(const torch::Tensor& pred, const torch::Tensor& target);

// Edge-aware smoothness of a disparity [B, 1, h, w] against the image at the same size:
// mean |d_x disp*| e^{-|d_x I|} + mean |d_y disp*| e^{-|d_y I|}, disp* = disp / mean(disp).
torch::Tensor smoothness_loss(const torch::Tensor& disp, const torch::Tensor& image);

// Samples `source` [B, C, H, W] where the target pixels land: depth [B, 1, H, W] of the
// target, intrinsics K [B, 4, 4] at this size, T [B, 4, 4] target camera -> source camera.
// Bilinear grid_sample, border padding, align_corners = true (Monodepth2).
torch::Tensor warp_to_target(const torch::Tensor& source, const torch::Tensor& depth,
                             const torch::Tensor& K, const torch::Tensor& T);

struct PhotometricResult {
  torch::Tensor loss;          // scalar: mean of the per-pixel minimum
  torch::Tensor min_error;     // [B, 1, H, W] per-pixel minimum over all candidates
  torch::Tensor reprojection;  // [B, 1, H, W] minimum over the warped sources only
  torch::Tensor automask;      // [B, 1, H, W] 1 where a warped source won (bool)
};

// L_ph for one scale: `warped` are the sources warped into the target, `sources` the
// unwarped sources (identity reprojection, for auto-masking; may be empty to disable it).
PhotometricResult photometric_loss(const torch::Tensor& target,
                                   const std::vector<torch::Tensor>& warped,
                                   const std::vector<torch::Tensor>& sources);

// The identity reprojection of auto-masking: the per-pixel minimum over the unwarped
// sources' reprojection_loss (+ 1e-5, Monodepth2's tie-break), [B, 1, H, W]. It depends
// on the images only, so one computation serves every scale of a step.
torch::Tensor identity_reprojection(const torch::Tensor& target,
                                    const std::vector<torch::Tensor>& sources);

// photometric_loss with the identity reprojection already computed (undefined: no
// auto-masking).
PhotometricResult photometric_loss_with_identity(const torch::Tensor& target,
                                                 const std::vector<torch::Tensor>& warped,
                                                 const torch::Tensor& identity);

}  // namespace core
}  // namespace rcvc_depth
