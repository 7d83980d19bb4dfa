#include "rcvc_depth/core/train/objective.h"

#include <ATen/record_function.h>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/nets/conv_kernels.h"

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

// DepthNet on each frame (frame id -> input). When no batch norm follows its batch
// (frames_independent: eval mode, or frozen) and the inputs share a size, all frames go
// through one forward, which is the same per frame up to convolution rounding and, at
// batch 1, fewer and fuller convolutions (the adaptation window's consistency).
// With a memo (no autograd), frames it has seen are taken from it and only the others run.
std::map<int, DepthDecoderOutput> depth_forwards(DepthModel& depth,
                                                 const std::map<int, torch::Tensor>& inputs,
                                                 ForwardMemo* memo) {
  std::vector<torch::Tensor> xs;
  for (const auto& kv : inputs) xs.push_back(kv.second);
  auto forward = [&](const std::vector<torch::Tensor>& todo) {
    std::vector<DepthDecoderOutput> r;
    bool batch = todo.size() > 1 && frames_independent(*depth.encoder()) &&
                 frames_independent(*depth.decoder());
    for (const auto& x : todo) batch = batch && x.sizes() == todo[0].sizes();
    if (!batch) {
      for (const auto& x : todo) r.push_back(depth.forward(x));
      return r;
    }
    const DepthDecoderOutput all = depth.forward(torch::cat(todo, 0));
    const int64_t b = todo[0].size(0);
    auto slice = [b](const std::vector<torch::Tensor>& ts, int64_t k) {
      std::vector<torch::Tensor> sl;
      for (const auto& t : ts) sl.push_back(t.defined() ? t.narrow(0, k * b, b) : t);
      return sl;
    };
    for (int64_t k = 0; k < int64_t(todo.size()); ++k)
      r.push_back(DepthDecoderOutput{slice(all.disp, k), slice(all.features, k)});
    return r;
  };
  const std::vector<DepthDecoderOutput> outs =
      recall_or_compute(memo ? &memo->depth : nullptr, xs, forward);
  std::map<int, DepthDecoderOutput> out;
  size_t k = 0;
  for (const auto& kv : inputs) out.emplace(kv.first, outs[k++]);
  return out;
}

}  // namespace

LossTerms compute_objective(DepthModel& depth, PoseNet& pose, OffsetNet* offset, const Batch& batch,
                            const ObjectiveConfig& cfg, const std::map<int, torch::Tensor>* poses,
                            ForwardMemo* memo) {
  if (torch::GradMode::is_enabled()) memo = nullptr;  // outputs that autograd needs: computed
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
  // A card with focal_reference: the network's depth is that of the reference focal length;
  // each sample's camera sees it scaled by (fx / width) / focal_reference.
  const torch::Tensor focal = focal_depth_factor(batch.K, w, card.focal_reference);
  auto to_depth = [&](const torch::Tensor& disp) {
    const torch::Tensor d = disp_to_depth(disp, card.min_depth, card.max_depth).second;
    return focal.defined() ? d * focal : d;
  };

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
    const bool need_source_depth = (cfg.use_dfa && cfg.use_df) || cfg.use_vda || cfg.use_pc;
    std::map<int, torch::Tensor> frames{{0, input(0)}};
    if (need_source_depth) {
      for (int f : sources) frames.emplace(f, input(f));
    }
    src_out = depth_forwards(depth, frames, memo);
    out = src_out.at(0);
    src_out.erase(0);
  }
  torch::Tensor pose_sup = zero;
  {
    RECORD_USER_SCOPE("rcvc::posenet");
    // PoseNet where no pose is given, or to supervise it by the given ones.
    std::map<int, torch::Tensor> pairs;
    for (int f : sources) {
      if (!(poses && poses->count(f)) || cfg.pose_supervision > 0) pairs.emplace(f, input(f));
    }
    const std::map<int, torch::Tensor> T =
        pose->transforms(input(0), pairs, memo ? &memo->pose : nullptr);
    for (int f : sources) {
      if (poses && poses->count(f)) {
        L.poses[f] = poses->at(f);
        if (cfg.pose_supervision > 0) {
          const torch::Tensor d = (T.at(f).slice(1, 0, 3) - L.poses[f].slice(1, 0, 3)).abs();
          pose_sup = pose_sup +
                     (cfg.pose_rotation_weight * d.slice(2, 0, 3).sum() + d.slice(2, 3, 4).sum()) /
                         double(d.numel());
          L.posenet_poses[f] = T.at(f).detach();
        }
      } else {
        L.poses[f] = T.at(f);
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
    const torch::Tensor dep = to_depth(d_full);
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
    std::vector<torch::Tensor> source_images, source_features;
    for (int f : sources) {
      source_images.push_back(images.at(f));
      if (cfg.use_df) source_features.push_back(src_out.at(f).features.at(level));
    }
    if (!cfg.use_df) {
      for (const auto& r :
           (*offset)->reconstruction_losses(target, source_images, memo ? &memo->phi : nullptr))
        re = re + r;
    } else {
      for (const DfaTerms& t :
           (*offset)->dfa_losses(target, source_images, out.features.at(level), source_features,
                                 cfg.normalise_df, memo ? &memo->phi : nullptr)) {
        re = re + t.re;
        df = df + t.df;
      }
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
    const torch::Tensor depth_t = to_depth(out.disp.at(0));
    const torch::Tensor P_t = backproject_depth(depth_t, inv_K);
    torch::Tensor vda = zero, pc = zero;
    for (int f : sources) {
      const torch::Tensor depth_s = to_depth(src_out.at(f).disp.at(0));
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
