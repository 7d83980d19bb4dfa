// OffsetNet and the Depth Feature Alignment loss (paper Eqs. for f_align, L_RE, L_DF,
// L_DFA). A feature extractor Phi maps each RGB frame to F at 1/4 resolution; a
// TDAN-style alignment network predicts the offset field Theta_{t+m->t} from [F_{t+m},
// F_t] and aligns F_{t+m} with a deformable convolution f_dc; a three-convolution
// reconstruction network Re rebuilds I_t from the aligned feature. The same f_dc with the
// same Theta then aligns the depth decoder's features of frame t+m to frame t.
//
// Depth features: the decoder's output of (upconv, 2, 1), 64 channels at 1/4 resolution.
// It is the finest decoder level whose channel count (64) matches Phi's, so f_dc (64 -> 64)
// serves both feature maps with one set of weights, and 1/4 resolution keeps the offset
// field small (G * 2 * 9 = 144 channels at 160 x 48 for 640 x 192) while still resolving
// object boundaries.
#pragma once

#include <torch/torch.h>

#include <array>
#include <vector>

#include "rcvc_depth/core/adapt/forward_memo.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/nets/deform_conv.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

struct OffsetNetOptions {
  int64_t channels = 64;            // feature channels of Phi and of the depth features
  int64_t deformable_groups = 8;    // G in the paper
  int64_t depth_feature_level = 2;  // DepthDecoderOutput::features index (1/4 resolution)
};

struct AlignmentOutput {
  torch::Tensor offset;         // Theta_{t+m->t}: [B, 2*G*9, H/4, W/4]
  torch::Tensor aligned;        // F^_{t+m->t}: [B, C, H/4, W/4]
  torch::Tensor reconstructed;  // I^_{t+m->t} = Re(F^): [B, 3, H, W]
};

struct DfaTerms {
  torch::Tensor re;  // L_RE = mean ||I_t - Re(F^)||^2
  // L_DF = mean ||F^D_t - f_dc(F^D_{t+m}, Theta)||^2, divided (when normalised) by the
  // features' spatial variance, (var F^D_t + var f_dc(.)) / 2 (per channel over the image,
  // averaged; + 1e-4). Unnormalised, its cheapest way down is features without spatial
  // structure (shrunk or constant: then f_dc of one equals the other everywhere), and
  // that is a constant disparity: L_DF was ~50x L_ph when DFA joined and DepthNet
  // flattened. In units of the spatial variance, flat features are the most expensive
  // case and only aligned structure lowers it; uncorrelated features score about 2.
  torch::Tensor df;
  torch::Tensor dfa;  // L_RE + L_DF
};

class OffsetNetImpl : public torch::nn::Module {
 public:
  explicit OffsetNetImpl(const OffsetNetOptions& options = {});

  // Phi(I): [B, 3, H, W] in [0, 1] -> [B, C, H/4, W/4] (H, W multiples of 4).
  torch::Tensor extract(const torch::Tensor& image);
  // f_align(F_{t+m}, F_t) and Re.
  AlignmentOutput align(const torch::Tensor& feature_src, const torch::Tensor& feature_ref);
  // f_dc with a given offset field (the depth-feature branch).
  torch::Tensor deform(const torch::Tensor& feature, const torch::Tensor& offset);

  // L_RE only (OffsetNet's own objective).
  torch::Tensor reconstruction_loss(const torch::Tensor& image_ref, const torch::Tensor& image_src);
  // L_DFA for one source frame: the images and the depth features of both frames.
  DfaTerms dfa_loss(const torch::Tensor& image_ref, const torch::Tensor& image_src,
                    const torch::Tensor& depth_feature_ref, const torch::Tensor& depth_feature_src,
                    bool normalise = true);
  // reconstruction_loss / dfa_loss for several source frames against one reference, in
  // one batch: the reference's features are extracted once (not once per source) and
  // all sources are aligned in one forward. The same terms up to convolution rounding.
  // `memo` (optional, no autograd): Phi of the images it has seen is taken from it, the
  // others extracted (in one batch) and added.
  std::vector<torch::Tensor> reconstruction_losses(const torch::Tensor& image_ref,
                                                   const std::vector<torch::Tensor>& image_src,
                                                   InputMemo<torch::Tensor>* memo = nullptr);
  std::vector<DfaTerms> dfa_losses(const torch::Tensor& image_ref,
                                   const std::vector<torch::Tensor>& image_src,
                                   const torch::Tensor& depth_feature_ref,
                                   const std::vector<torch::Tensor>& depth_feature_src,
                                   bool normalise = true, InputMemo<torch::Tensor>* memo = nullptr);

  const OffsetNetOptions& options() const { return options_; }
  // Eval mode, grad mode off and switches().onednn_inference: extract and align run their
  // convolutions through inference_conv2d (oneDNN at every size), activations in place;
  // the module forward's values up to convolution rounding. Otherwise the module forward.
  bool takes_inference_path() const;

 private:
  // align() of every source against the reference, batched: sources stacked along the
  // batch dimension in order.
  AlignmentOutput align_sources(const torch::Tensor& image_ref,
                                const std::vector<torch::Tensor>& image_src,
                                InputMemo<torch::Tensor>* memo);

  OffsetNetOptions options_;
  torch::nn::Sequential phi_{nullptr}, offset_head_{nullptr}, re_{nullptr};
  torch::nn::Conv2d offset_out_{nullptr};
  DeformConv2d dcn_{nullptr};
  // The inference path's kernels of phi_, offset_head_, re_ (a pack per convolution, in
  // order) and offset_out_ (PackedConv: each weight reordered once per input size).
  std::array<PackedConv, 4> phi_packs_;
  std::array<PackedConv, 2> head_packs_;
  std::array<PackedConv, 3> re_packs_;
  PackedConv out_pack_;
};
TORCH_MODULE(OffsetNet);

}  // namespace core
}  // namespace rcvc_depth
