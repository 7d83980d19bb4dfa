#include "rcvc_depth/core/objective.h"

#include <ATen/record_function.h>

#include "rcvc_depth/core/camera.h"
#include "rcvc_depth/core/losses/photometric.h"

namespace rcvc_depth {
namespace core {

namespace F = torch::nn::functional;

namespace {

torch::Tensor resize(const torch::Tensor& x, int64_t h, int64_t w, bool area) {
  if (x.size(2) == h && x.size(3) == w) return x;
  auto o = F::InterpolateFuncOptions().size(std::vector<int64_t>{h, w});
  if (area) return F::interpolate(x, o.mode(torch::kArea));
  return F::interpolate(x, o.mode(torch::kBilinear).align_corners(false));
}

}  // namespace

LossTerms compute_objective(DepthModel& depth, PoseNet& pose, OffsetNet* offset, const Batch& batch,
                            const ObjectiveConfig& cfg, const std::map<int, torch::Tensor>* poses) {
  const auto& images = batch.images;
  auto input = [&](int f) {
    auto it = batch.inputs.find(f);
    return it != batch.inputs.end() ? it->second : images.at(f);
  };
  const torch::Tensor target = images.at(0);
  const int64_t h = target.size(2), w = target.size(3);
  std::vector<int> sources;
  for (const auto& kv : images) {
    if (kv.first != 0) sources.push_back(kv.first);
  }
  TORCH_CHECK(!sources.empty(), "compute_objective: need source frames besides frame 0");
  const ModelCard& card = depth.card();

  LossTerms L;
  const torch::Tensor zero = torch::zeros({}, target.options());
  L.re = L.df = L.dfa = L.vda = L.pc = L.pose = zero;

  // DepthNet on the target (and on the sources when a cross-view term needs them).
  // The RECORD_USER_SCOPEs name the parts in a profile (bench_train_step); they cost
  // nothing when no profiler runs.
  std::map<int, DepthDecoderOutput> src_out;
  DepthDecoderOutput out;
  {
    RECORD_USER_SCOPE("rcvc::depthnet");
    out = depth.forward(input(0));
    const bool need_source_depth = (cfg.use_dfa && cfg.use_df) || cfg.use_vda || cfg.use_pc;
    if (need_source_depth) {
      for (int f : sources) src_out.emplace(f, depth.forward(input(f)));
    }
  }
  torch::Tensor pose_sup = zero;
  {
    RECORD_USER_SCOPE("rcvc::posenet");
    for (int f : sources) {
      if (poses && poses->count(f)) {
        L.poses[f] = poses->at(f);
        if (cfg.pose_supervision > 0) {
          const torch::Tensor T = pose->transform(input(0), input(f), f);
          const torch::Tensor d = (T.slice(1, 0, 3) - L.poses[f].slice(1, 0, 3)).abs();
          pose_sup = pose_sup +
                     (cfg.pose_rotation_weight * d.slice(2, 0, 3).sum() + d.slice(2, 3, 4).sum()) /
                         double(d.numel());
          L.posenet_poses[f] = T.detach();
        }
      } else {
        L.poses[f] = pose->transform(input(0), input(f), f);
        L.posenet_poses[f] = L.poses[f].detach();
      }
    }
  }

  // L_ph and L_sm per scale, disparities upsampled to full resolution (Monodepth2).
  torch::Tensor ph = zero, sm = zero;
  torch::Tensor identity;  // the same at every scale (full-resolution images): once
  if (cfg.automask) {
    std::vector<torch::Tensor> unwarped;
    for (int f : sources) unwarped.push_back(images.at(f));
    identity = identity_reprojection(target, unwarped);
  }
  for (int s : cfg.scales) {
    RECORD_USER_SCOPE("rcvc::photometric");
    const torch::Tensor disp = out.disp.at(s);
    const torch::Tensor d_full = resize(disp, h, w, false);
    const torch::Tensor dep = disp_to_depth(d_full, card.min_depth, card.max_depth).second;
    std::vector<torch::Tensor> warped;
    for (int f : sources) {
      warped.push_back(warp_to_target(images.at(f), dep, batch.K, L.poses.at(f)));
    }
    const PhotometricResult r = photometric_loss_with_identity(target, warped, identity);
    ph = ph + r.loss;
    const torch::Tensor color = resize(target, disp.size(2), disp.size(3), true);
    sm = sm + smoothness_loss(disp, color) / double(1 << s);
    if (s == 0) {
      L.error_map = r.min_error.detach();
      L.disp = d_full;
    }
  }
  const double ns = double(cfg.scales.size());
  L.photometric = ph / ns;
  L.smoothness = sm / ns;
  L.total = L.photometric + cfg.smoothness * L.smoothness;
  if (cfg.pose_supervision > 0) {
    L.pose = pose_sup / double(sources.size());
    L.total = L.total + cfg.pose_supervision * L.pose;
  }

  // L_DFA: OffsetNet's alignment of frame t+m to t, reused on the depth features.
  if (cfg.use_dfa) {
    RECORD_USER_SCOPE("rcvc::dfa");
    TORCH_CHECK(offset != nullptr, "compute_objective: DFA needs an OffsetNet");
    const int64_t level = (*offset)->options().depth_feature_level;
    torch::Tensor re = zero, df = zero;
    for (int f : sources) {
      if (!cfg.use_df) {
        re = re + (*offset)->reconstruction_loss(target, images.at(f));
        continue;
      }
      const DfaTerms t = (*offset)->dfa_loss(target, images.at(f), out.features.at(level),
                                             src_out.at(f).features.at(level), cfg.normalise_df);
      re = re + t.re;
      df = df + t.df;
    }
    L.re = re / double(sources.size());
    L.df = df / double(sources.size());
    L.dfa = L.re + L.df;
    const double w_df = cfg.df_weight < 0 ? cfg.dfa_weight : cfg.df_weight;
    L.total = L.total + cfg.dfa_weight * L.re + w_df * L.df;
  }

  // L_VDA (or L_pc): the cloud of frame t against the cloud of t+m moved into frame t.
  if (cfg.use_vda || cfg.use_pc) {
    RECORD_USER_SCOPE("rcvc::vda");
    const torch::Tensor inv_K = torch::inverse(batch.K);
    const torch::Tensor depth_t =
        disp_to_depth(out.disp.at(0), card.min_depth, card.max_depth).second;
    const torch::Tensor P_t = backproject_depth(depth_t, inv_K);
    torch::Tensor vda = zero, pc = zero;
    for (int f : sources) {
      const torch::Tensor depth_s =
          disp_to_depth(src_out.at(f).disp.at(0), card.min_depth, card.max_depth).second;
      // T maps t -> t+m; its inverse brings the t+m cloud into frame t. The pose is held
      // fixed here (PoseNet learns from L_ph): otherwise the cheapest way to make the two
      // clouds agree is to predict no motion at all.
      const torch::Tensor P_s =
          torch::matmul(torch::inverse(L.poses.at(f).detach()), backproject_depth(depth_s, inv_K));
      if (cfg.use_vda) vda = vda + vda_loss(P_t, P_s, cfg.voxel);
      if (cfg.use_pc) pc = pc + point_cloud_loss(P_t, P_s);
    }
    if (cfg.use_vda) {
      L.vda = vda / double(sources.size());
      L.total = L.total + cfg.vda_weight * L.vda;
    }
    if (cfg.use_pc) {
      L.pc = pc / double(sources.size());
      L.total = L.total + cfg.pc_weight * L.pc;
    }
  }
  return L;
}

}  // namespace core
}  // namespace rcvc_depth
