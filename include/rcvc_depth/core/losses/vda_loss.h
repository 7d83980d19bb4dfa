// Voxel Density Alignment (paper Eqs. for nu(P), C_i, rho, the STE and L_VDA) and the
// point-cloud alignment baseline L_pc.
//
// Gradient. The paper's STE acts on the floored voxel index, whose derivative is zero, so
// as written no gradient reaches the points. Here the count of cell j is, per axis a,
//   C_j = sum_i prod_a m_a(u_ia, j_a),  u = (p - lo) / delta (unfloored voxel coordinates),
// with the forward membership m_a = [floor(u_ia) == j_a] (the exact count, as the paper's
// n - ||sign(|V - j|)||_1) and the backward of the paper's STE, Htanh, applied to the
// distance from the cell centre:  m_a ~ 1 - Htanh(|u_ia - (j_a + 1/2)|)  (a tent of
// width 2 cells), so
//   dC_j / du_ia = -sign(u_ia - (j_a + 1/2)) * [|u_ia - (j_a + 1/2)| < 1] * prod_{b != a} m_b.
// A point thus feels the cell it is in and the neighbouring cell it is closest to along
// each axis: moving it towards an under-populated neighbour lowers the KL.
#pragma once

#include <torch/torch.h>

#include <array>

namespace rcvc_depth {
namespace core {

struct VoxelGridConfig {
  // Cells along camera x (right), y (down: the vertical axis) and z (forward).
  int64_t nx = 40, ny = 24, nz = 40;
  // Adaptive: bounds from robust quantiles of the frame-t cloud (mono depth has no
  // metric scale). Otherwise the metric box below, in camera coordinates (metres).
  bool adaptive = true;
  double low_quantile = 0.01, high_quantile = 0.99;
  double margin = 0.05;  // adaptive box grown by this share of its size on each side
  std::array<double, 3> metric_min{-20.0, -3.0, 0.5};
  std::array<double, 3> metric_max{20.0, 3.0, 80.0};
  // Additive smoothing: every cell of both clouds gets a = smoothing * n_t / N points
  // (`smoothing` in units of frame t's mean points per voxel, so the same value means the
  // same at any resolution) before normalising, rho~ = (C + a) / (n + a N), and
  // L_VDA = KL(rho~_t || rho~_s).
  // It keeps the KL finite where a source cell is empty, keeps it a true divergence
  // (>= 0, zero only for equal densities), and bounds how loud an empty cell is. With a
  // bare 1e-6 inside the logs, the KL of two sparse clouds (320x96 points over 40x24x40
  // cells: ~0.8 points a cell) was mostly empty-cell terms log(rho_t / 1e-6), and their
  // gradient outweighed L_ph's 200-1000x at the paper's gamma: Adam followed VDA alone
  // and DepthNet collapsed to a constant. smoothing = 5 brings the weighted VDA gradient
  // to L_ph's order (measured in docs/training.md).
  double smoothing = 5.0;
  int64_t cells() const { return nx * ny * nz; }
};

struct VoxelBounds {
  torch::Tensor lo, hi;  // [B, 3], no gradient
};

// points: [B, 3, n] (or [B, 4, n] homogeneous; the 4th row is ignored).
VoxelBounds voxel_bounds(const torch::Tensor& points_t, const VoxelGridConfig& cfg);

// Continuous voxel coordinates u = (p - lo) / delta, [B, n, 3].
torch::Tensor voxel_coordinates(const torch::Tensor& points, const VoxelBounds& b,
                                const VoxelGridConfig& cfg);

// Exact per-cell counts [B, cells] of points inside the grid (outside points are
// dropped); backward is the straight-through gradient above. O(n + cells).
torch::Tensor voxel_counts(const torch::Tensor& coords, const VoxelGridConfig& cfg);

// The same counts by the paper's literal formulation, C_j = n - ||sign(|V - j|)||_1 over
// an [n, cells] table, with the same STE: for small clouds and tests only.
torch::Tensor voxel_counts_reference(const torch::Tensor& coords, const VoxelGridConfig& cfg);

// KL(rho~_t || rho~_s) per batch element from counts [B, cells], rho~ = (C + a) /
// (sum(C) + a cells), a = smoothing * sum(C_t) / cells (smoothing > 0).
torch::Tensor kl_from_counts(const torch::Tensor& counts_t, const torch::Tensor& counts_s,
                             double smoothing);

// L_VDA = KL(rho_t || rho_{t+m->t}), averaged over the batch. points_t: the cloud of
// frame t; points_s: the cloud of frame t+m transformed into frame t.
torch::Tensor vda_loss(const torch::Tensor& points_t, const torch::Tensor& points_s,
                       const VoxelGridConfig& cfg = {});
torch::Tensor vda_loss_reference(const torch::Tensor& points_t, const torch::Tensor& points_s,
                                 const VoxelGridConfig& cfg = {});

// L_pc: mean L1 distance between corresponding points of the two clouds.
torch::Tensor point_cloud_loss(const torch::Tensor& points_t, const torch::Tensor& points_s);

}  // namespace core
}  // namespace rcvc_depth
