// Rigid transforms from PoseNet outputs (axis-angle + translation), Monodepth2 conventions.
#pragma once

#include <torch/torch.h>

namespace rcvc_depth {
namespace core {

// Rotation [B, 4, 4] from axis-angle vectors [B, 3] or [B, 1, 3] (Rodrigues).
torch::Tensor rot_from_axisangle(const torch::Tensor& axisangle);

// Translation matrix [B, 4, 4] from translation vectors [B, 3] or [B, 1, 3].
torch::Tensor translation_matrix(const torch::Tensor& translation);

// M = T(t) R(axisangle); with invert, M = R^T T(-t), the inverse transform.
torch::Tensor transformation_from_parameters(const torch::Tensor& axisangle,
                                             const torch::Tensor& translation, bool invert = false);

}  // namespace core
}  // namespace rcvc_depth
