#include "rcvc_depth/core/geometry/pose.h"

#include <cmath>

namespace rcvc_depth {
namespace core {
namespace {

torch::Tensor as_vectors(const torch::Tensor& v, const char* what) {
  TORCH_CHECK(v.size(-1) == 3 && (v.dim() == 2 || (v.dim() == 3 && v.size(1) == 1)), what,
              " must be [B,3] or [B,1,3], got ", v.sizes());
  return v.reshape({v.size(0), 3});
}

}  // namespace

torch::Tensor rot_from_axisangle(const torch::Tensor& axisangle) {
  torch::Tensor vec = as_vectors(axisangle, "rot_from_axisangle: axisangle");
  torch::Tensor angle = vec.norm(2, 1, true);  // [B, 1]
  torch::Tensor axis = vec / (angle + 1e-7);
  torch::Tensor ca = torch::cos(angle).squeeze(1), sa = torch::sin(angle).squeeze(1);
  torch::Tensor C = 1 - ca;
  torch::Tensor x = axis.select(1, 0), y = axis.select(1, 1), z = axis.select(1, 2);
  torch::Tensor zero = torch::zeros_like(x), one = torch::ones_like(x);
  torch::Tensor rows =
      torch::stack({x * x * C + ca, x * y * C - z * sa, z * x * C + y * sa, zero,  //
                    x * y * C + z * sa, y * y * C + ca, y * z * C - x * sa, zero,  //
                    z * x * C - y * sa, y * z * C + x * sa, z * z * C + ca, zero,  //
                    zero, zero, zero, one},
                   1);
  return rows.view({vec.size(0), 4, 4});
}

torch::Tensor translation_matrix(const torch::Tensor& translation) {
  torch::Tensor t = as_vectors(translation, "translation_matrix: translation");
  torch::Tensor T = torch::eye(4, t.options()).unsqueeze(0).repeat({t.size(0), 1, 1});
  T.slice(1, 0, 3).select(2, 3).copy_(t);
  return T;
}

torch::Tensor transformation_from_parameters(const torch::Tensor& axisangle,
                                             const torch::Tensor& translation, bool invert) {
  torch::Tensor R = rot_from_axisangle(axisangle);
  torch::Tensor t = as_vectors(translation, "transformation_from_parameters: translation");
  if (invert) {
    return torch::matmul(R.transpose(1, 2), translation_matrix(-t));
  }
  return torch::matmul(translation_matrix(t), R);
}

PoseErrors pose_errors(const torch::Tensor& estimated, const torch::Tensor& truth) {
  TORCH_CHECK(estimated.dim() == 3 && estimated.sizes() == truth.sizes() &&
                  estimated.size(1) == 4 && estimated.size(2) == 4 && estimated.size(0) > 0,
              "pose_errors: need two [N, 4, 4] stacks of the same N > 0, got ", estimated.sizes(),
              " and ", truth.sizes());
  const torch::Tensor E = estimated.to(torch::kFloat64).cpu(), G = truth.to(torch::kFloat64).cpu();
  auto angle_deg = [](const torch::Tensor& R) {  // [N, 3, 3] -> [N]
    const torch::Tensor c = ((R.diagonal(0, 1, 2).sum(1) - 1.0) / 2.0).clamp(-1.0, 1.0);
    return torch::acos(c) * (180.0 / M_PI);
  };
  const torch::Tensor Re = E.slice(1, 0, 3).slice(2, 0, 3), Rg = G.slice(1, 0, 3).slice(2, 0, 3);
  const torch::Tensor te = E.slice(1, 0, 3).select(2, 3), tg = G.slice(1, 0, 3).select(2, 3);
  PoseErrors r;
  r.pairs = size_t(E.size(0));
  r.rotation_deg = angle_deg(torch::matmul(Re.transpose(1, 2), Rg)).mean().item<double>();
  r.constant_rotation_deg = angle_deg(Rg).mean().item<double>();
  r.translation_m = (te - tg).norm(2, 1).mean().item<double>();
  const torch::Tensor ng = tg.norm(2, 1);
  r.true_translation_m = ng.mean().item<double>();
  r.t_ratio = (te.norm(2, 1) / ng.clamp_min(1e-9)).median().item<double>();
  r.translation_scaled_m = (te / r.t_ratio - tg).norm(2, 1).mean().item<double>();
  r.constant_translation_m = (tg - tg.mean(0, true)).norm(2, 1).mean().item<double>();
  return r;
}

}  // namespace core
}  // namespace rcvc_depth
