#include "rcvc_depth/core/geometry/camera.h"

#include <stdexcept>

namespace rcvc_depth {
namespace core {

std::pair<torch::Tensor, torch::Tensor> disp_to_depth(const torch::Tensor& disp, double min_depth,
                                                      double max_depth) {
  const double min_disp = 1.0 / max_depth;
  const double max_disp = 1.0 / min_depth;
  torch::Tensor scaled = min_disp + (max_disp - min_disp) * disp;
  return {scaled, 1.0 / scaled};
}

torch::Tensor depth_to_disp(const torch::Tensor& depth, double min_depth, double max_depth) {
  const double min_disp = 1.0 / max_depth;
  const double max_disp = 1.0 / min_depth;
  return (1.0 / depth - min_disp) / (max_disp - min_disp);
}

torch::Tensor focal_depth_factor(const torch::Tensor& K, int64_t width, double focal_reference) {
  if (!(focal_reference > 0)) return {};
  TORCH_CHECK(K.dim() == 3 && K.size(1) >= 3 && K.size(2) >= 3,
              "focal_depth_factor: K must be [B, 4, 4] or [B, 3, 3], got ", K.sizes());
  return (K.select(1, 0).select(1, 0) / (double(width) * focal_reference)).view({-1, 1, 1, 1});
}

double focal_depth_factor(double fx, double width, double focal_reference) {
  return focal_reference > 0 ? fx / (width * focal_reference) : 1.0;
}

torch::Tensor intrinsics_matrix(double fx, double fy, double cx, double cy, int64_t batch) {
  torch::Tensor K = torch::eye(4, torch::kFloat32);
  K[0][0] = fx;
  K[1][1] = fy;
  K[0][2] = cx;
  K[1][2] = cy;
  return K.unsqueeze(0).repeat({batch, 1, 1});
}

torch::Tensor scale_intrinsics(const torch::Tensor& K, double sx, double sy) {
  const int64_t n = K.size(-1);
  if (K.dim() < 2 || K.size(-2) != n || (n != 3 && n != 4)) {
    throw std::invalid_argument("scale_intrinsics: K must be [..., 3, 3] or [..., 4, 4]");
  }
  torch::Tensor scale = torch::ones({n, 1}, K.options());
  scale[0] = sx;  // row 0 holds fx, (skew), cx
  scale[1] = sy;  // row 1 holds fy, cy
  return K * scale;
}

torch::Tensor pixel_grid(int64_t height, int64_t width, const torch::TensorOptions& options) {
  torch::Tensor v = torch::arange(height, options).view({height, 1}).expand({height, width});
  torch::Tensor u = torch::arange(width, options).view({1, width}).expand({height, width});
  return torch::stack({u.reshape(-1), v.reshape(-1), torch::ones({height * width}, options)}, 0);
}

torch::Tensor backproject_depth(const torch::Tensor& depth, const torch::Tensor& inv_K) {
  TORCH_CHECK(depth.dim() == 4 && depth.size(1) == 1, "backproject_depth: depth must be [B,1,H,W]");
  TORCH_CHECK(inv_K.dim() == 3 && inv_K.size(1) == 4 && inv_K.size(2) == 4,
              "backproject_depth: inv_K must be [B,4,4]");
  const int64_t b = depth.size(0), h = depth.size(2), w = depth.size(3);
  torch::Tensor pix = pixel_grid(h, w, depth.options());                         // [3, HW]
  torch::Tensor rays = torch::matmul(inv_K.slice(1, 0, 3).slice(2, 0, 3), pix);  // [B, 3, HW]
  torch::Tensor points = depth.reshape({b, 1, h * w}) * rays;
  return torch::cat({points, torch::ones({b, 1, h * w}, depth.options())}, 1);
}

torch::Tensor project_points(const torch::Tensor& points, const torch::Tensor& K,
                             const torch::Tensor& T, int64_t height, int64_t width, double eps) {
  TORCH_CHECK(points.dim() == 3 && points.size(1) == 4 && points.size(2) == height * width,
              "project_points: points must be [B,4,H*W]");
  const int64_t b = points.size(0);
  torch::Tensor P = torch::matmul(K, T).slice(1, 0, 3);  // [B, 3, 4]
  torch::Tensor cam = torch::matmul(P, points);          // [B, 3, HW]
  torch::Tensor pix = cam.slice(1, 0, 2) / (cam.slice(1, 2, 3) + eps);
  pix = pix.view({b, 2, height, width}).permute({0, 2, 3, 1});
  torch::Tensor norm = torch::tensor(
      {static_cast<float>(width - 1), static_cast<float>(height - 1)}, points.options());
  return (pix / norm - 0.5) * 2.0;
}

torch::Tensor grid_to_pixels(const torch::Tensor& grid, int64_t height, int64_t width) {
  torch::Tensor norm = torch::tensor(
      {static_cast<float>(width - 1), static_cast<float>(height - 1)}, grid.options());
  return (grid / 2.0 + 0.5) * norm;
}

}  // namespace core
}  // namespace rcvc_depth
