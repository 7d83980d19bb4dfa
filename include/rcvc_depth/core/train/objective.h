// The training objective (paper Eq. of the overall pipeline):
//   L = L_ph + alpha L_sm + beta L_DFA + gamma L_VDA,  paper: alpha, beta, gamma = 0.01, 0.05,
//   0.05,
// here L_DFA's two parts weighted apart, beta L_RE + w_df L_DF, and w_df = gamma = 0.005
// (at 0.05 their gradients outweighed L_ph's and DepthNet collapsed: docs/training.md),
// with L_pc in place of L_VDA for the ablation. One implementation serves offline
// training and the online adaptation nodelet.
#pragma once

#include <torch/torch.h>

#include <map>
#include <vector>

#include "rcvc_depth/core/adapt/forward_memo.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/nets/offset_net.h"
#include "rcvc_depth/core/nets/pose_net.h"

namespace rcvc_depth {
namespace core {

struct ObjectiveConfig {
  std::vector<int> scales{0, 1, 2, 3};
  double smoothness = 0.01;  // alpha (per scale divided by 2^s, as Monodepth2)
  double dfa_weight = 0.05;  // beta, on L_RE (and on L_DF when df_weight < 0)
  // Weight of L_DF (normalised, ~2 for unaligned features). With beta on it, its gradient
  // into DepthNet was 15-35x L_ph's when it joined and flattened the disparity (std
  // halved in 60 steps); 0.005 brings it to L_ph's order (docs/training.md).
  double df_weight = 0.005;
  // gamma. The paper's 0.05 made VDA's gradient 2-3x L_ph's and flattened the disparity
  // to a constant within 35 steps of joining (smoothness 1e-2 -> 1e-9); at 0.005 it held.
  double vda_weight = 0.005;
  double pc_weight = 0.005;  // weight of L_pc when it replaces L_VDA (the same slot)
  bool use_dfa = true;
  bool use_vda = true;
  bool use_pc = false;  // point-cloud alignment instead of VDA (ablation)
  bool automask = true;
  // L_DF on scale-free features (see DfaTerms::df); false: the paper's plain squared error.
  bool normalise_df = true;
  // With use_dfa, false trains OffsetNet on L_RE alone (no L_DF, DepthNet untouched): the
  // trainer's warm-up, so the offsets mean something when L_DF joins.
  bool use_df = true;
  // With known poses (`poses` of compute_objective): the warping uses them, and PoseNet,
  // which no loss would then reach, is trained beside by regression onto them with this
  // weight (L_pose = mean over the 3x4 entries of |T_PoseNet - T_known|, the 9 rotation
  // entries weighted by pose_rotation_weight; its gradient reaches PoseNet only).
  // 0: PoseNet is left alone (online adaptation with TF poses).
  double pose_supervision = 0.0;
  // A frame's rotation is ~0.01-0.03 rad against ~1 m of translation: with equal weights
  // (1) PoseNet learnt the mean speed and a constant yaw (docs/training.md); 10 makes it
  // learn the rotation.
  double pose_rotation_weight = 1.0;
  VoxelGridConfig voxel;
};

struct Batch {
  std::map<int, torch::Tensor> images;  // frame id (0, -1, 1) -> [B, 3, H, W] in [0, 1]
  std::map<int, torch::Tensor> inputs;  // the same after colour augmentation (empty: images)
  torch::Tensor K;                      // [B, 4, 4] intrinsics at H x W
};

struct LossTerms {
  torch::Tensor total, photometric, smoothness, re, df, dfa, vda, pc, pose;  // scalars
  torch::Tensor disp;                  // [B, 1, H, W] target disparity at scale 0
  torch::Tensor error_map;             // [B, 1, H, W] per-pixel photometric minimum at scale 0
  std::map<int, torch::Tensor> poses;  // frame id -> T target -> source used
  // PoseNet's own estimate where it was run (all frames without known poses; with
  // pose_supervision, every frame), detached.
  std::map<int, torch::Tensor> posenet_poses;
};

// `poses` (optional): frame id -> T [B, 4, 4] target -> source, e.g. from TF; frames
// without one use PoseNet. `offset` may be null when DFA is off. `memo` (optional, used
// only with grad mode off): the networks' outputs on frames seen before with the same
// weights are taken from it, and the new ones added (core/adapt/forward_memo.h).
LossTerms compute_objective(DepthModel& depth, PoseNet& pose, OffsetNet* offset, const Batch& batch,
                            const ObjectiveConfig& cfg,
                            const std::map<int, torch::Tensor>* poses = nullptr,
                            ForwardMemo* memo = nullptr);

}  // namespace core
}  // namespace rcvc_depth
