// Pinhole camera geometry on batched tensors, with Monodepth2's conventions.
#pragma once

#include <torch/torch.h>

#include <utility>

namespace rcvc_depth {
namespace core {

// Monodepth2's depth range for disp_to_depth.
constexpr double kMinDepth = 0.1;
constexpr double kMaxDepth = 100.0;

// Maps a sigmoid disparity in [0, 1] to (scaled disparity, depth) with depth in
// [min_depth, max_depth]: scaled = 1/max + (1/min - 1/max) * disp, depth = 1/scaled.
std::pair<torch::Tensor, torch::Tensor> disp_to_depth(const torch::Tensor& disp,
                                                      double min_depth = kMinDepth,
                                                      double max_depth = kMaxDepth);

// Inverse of disp_to_depth: the sigmoid disparity that yields `depth`.
torch::Tensor depth_to_disp(const torch::Tensor& depth, double min_depth = kMinDepth,
                            double max_depth = kMaxDepth);

// The depth factor of a network trained for a reference focal length (the model card's
// focal_reference, fx / width): (K[b, 0, 0] / width) / focal_reference per sample of K
// [B, 4, 4] (or [B, 3, 3]) at an image `width` pixels wide, [B, 1, 1, 1]; undefined when
// focal_reference <= 0 (no scaling).
torch::Tensor focal_depth_factor(const torch::Tensor& K, int64_t width, double focal_reference);

// The same for one camera: (fx / width) / focal_reference, 1 when focal_reference <= 0.
double focal_depth_factor(double fx, double width, double focal_reference);

// 4x4 intrinsics [B, 4, 4] (float32) from fx, fy, cx, cy in pixels.
torch::Tensor intrinsics_matrix(double fx, double fy, double cx, double cy, int64_t batch = 1);

// Intrinsics for an image resized by (sx, sy): fx, cx scale with sx; fy, cy with sy.
// Accepts [4, 4], [3, 3] or batched [B, 4, 4] / [B, 3, 3].
torch::Tensor scale_intrinsics(const torch::Tensor& K, double sx, double sy);

// Homogeneous pixel coordinates (u, v, 1) of an H x W image, [3, H*W], row-major,
// u = column index, v = row index (pixel centres at integers, as Monodepth2).
torch::Tensor pixel_grid(int64_t height, int64_t width, const torch::TensorOptions& options);

// Back-projection P = D(p) K^-1 p. depth [B, 1, H, W], inv_K [B, 4, 4]
// -> homogeneous camera points [B, 4, H*W].
torch::Tensor backproject_depth(const torch::Tensor& depth, const torch::Tensor& inv_K);

// Projects camera points [B, 4, N] (N = H*W) into a view with intrinsics K [B, 4, 4]
// after the rigid transform T [B, 4, 4]; returns the sampling grid [B, H, W, 2]
// normalised to [-1, 1] for grid_sample(align_corners = true).
torch::Tensor project_points(const torch::Tensor& points, const torch::Tensor& K,
                             const torch::Tensor& T, int64_t height, int64_t width,
                             double eps = 1e-7);

// Normalised grid [B, H, W, 2] -> pixel coordinates [B, H, W, 2] (align_corners = true).
torch::Tensor grid_to_pixels(const torch::Tensor& grid, int64_t height, int64_t width);

}  // namespace core
}  // namespace rcvc_depth
