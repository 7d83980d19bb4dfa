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

// How far estimated relative poses are from the true ones (rcvc_eval --poses), beside a
// guess that sees no image: no rotation and the mean true translation.
struct PoseErrors {
  size_t pairs = 0;
  double rotation_deg = 0;            // mean angle of R_est^T R_true
  double translation_m = 0;           // mean |t_est - t_true|
  double t_ratio = 0;                 // median |t_est| / |t_true| (the estimate's gauge)
  double translation_scaled_m = 0;    // mean |t_est / t_ratio - t_true|
  double constant_rotation_deg = 0;   // mean true rotation angle (error of no rotation)
  double constant_translation_m = 0;  // mean |mean(t_true) - t_true|
  double true_translation_m = 0;      // mean |t_true|
};
// `estimated`, `truth`: [N, 4, 4] (or [4, 4] each in a vector) rigid transforms.
PoseErrors pose_errors(const torch::Tensor& estimated, const torch::Tensor& truth);

}  // namespace core
}  // namespace rcvc_depth
