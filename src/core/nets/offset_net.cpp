#include "rcvc_depth/core/nets/offset_net.h"

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

namespace nn = torch::nn;

namespace {

nn::Conv2d conv3(int64_t in, int64_t out, int64_t stride = 1) {
  return nn::Conv2d(nn::Conv2dOptions(in, out, 3).stride(stride).padding(1));
}

constexpr double kSlope = 0.1;  // every LeakyReLU's

nn::LeakyReLU lrelu() { return nn::LeakyReLU(nn::LeakyReLUOptions().negative_slope(kSlope)); }

// A Sequential of Conv2d, LeakyReLU and PixelShuffle on the inference path: each
// convolution through inference_conv2d with its own pack (packs[i] for the i-th), the
// activations in place.
template <size_t N>
torch::Tensor run_inference(const nn::Sequential& seq, torch::Tensor x,
                            std::array<PackedConv, N>& packs) {
  size_t i = 0;
  for (const auto& m : seq->children()) {
    if (auto conv = std::dynamic_pointer_cast<nn::Conv2dImpl>(m)) {
      TORCH_CHECK(i < N, "OffsetNet: more convolutions than packs");
      x = inference_conv2d(x, nn::Conv2d(conv), &packs[i++]);
    } else if (m->as<nn::LeakyReLU>()) {
      torch::leaky_relu_(x, kSlope);
    } else if (const auto* p = m->as<nn::PixelShuffle>()) {
      x = torch::pixel_shuffle(x, p->options.upscale_factor());
    } else {
      TORCH_CHECK(false, "OffsetNet: no inference path for ", m->name());
    }
  }
  return x;
}

}  // namespace

OffsetNetImpl::OffsetNetImpl(const OffsetNetOptions& o) : options_(o) {
  const int64_t c = o.channels;
  // Phi: two stride-2 convs to 1/4 resolution, then two at that resolution.
  phi_ = register_module("phi", nn::Sequential(conv3(3, 32, 2), lrelu(), conv3(32, c, 2), lrelu(),
                                               conv3(c, c), lrelu(), conv3(c, c), lrelu()));
  // f_align: offsets from the concatenated features (TDAN), then f_dc.
  offset_head_ = register_module("offset_head",
                                 nn::Sequential(conv3(2 * c, c), lrelu(), conv3(c, c), lrelu()));
  dcn_ = register_module("dcn", DeformConv2d(DeformConv2dOptions(c, c)));
  offset_out_ = register_module("offset_out", conv3(c, dcn_->offset_channels(o.deformable_groups)));
  // Zero offsets at start: f_dc begins as a plain convolution.
  torch::NoGradGuard no_grad;
  offset_out_->weight.zero_();
  offset_out_->bias.zero_();
  // Re: three convolutions back to an RGB image at full resolution (pixel shuffle x4).
  re_ = register_module("re", nn::Sequential(conv3(c, c), lrelu(), conv3(c, c), lrelu(),
                                             conv3(c, 3 * 16), nn::PixelShuffle(4)));
}

bool OffsetNetImpl::takes_inference_path() const {
  return switches().onednn_inference && !torch::GradMode::is_enabled() && !is_training();
}

torch::Tensor OffsetNetImpl::extract(const torch::Tensor& image) {
  const torch::Tensor x = training_layout((image - 0.45) / 0.225);
  return takes_inference_path() ? run_inference(phi_, x, phi_packs_) : phi_->forward(x);
}

AlignmentOutput OffsetNetImpl::align(const torch::Tensor& feature_src,
                                     const torch::Tensor& feature_ref) {
  AlignmentOutput out;
  const torch::Tensor both = torch::cat({feature_src, feature_ref}, 1);
  if (takes_inference_path()) {
    out.offset =
        inference_conv2d(run_inference(offset_head_, both, head_packs_), offset_out_, &out_pack_);
    out.aligned = dcn_(feature_src, out.offset);  // deform_conv2d: its 1x1 on oneDNN
    out.reconstructed =
        run_inference(re_, torch::leaky_relu(out.aligned, kSlope), re_packs_).sigmoid_();
    return out;
  }
  out.offset = offset_out_(offset_head_->forward(both));
  out.aligned = dcn_(feature_src, out.offset);
  out.reconstructed = torch::sigmoid(re_->forward(torch::leaky_relu(out.aligned, kSlope)));
  return out;
}

torch::Tensor OffsetNetImpl::deform(const torch::Tensor& feature, const torch::Tensor& offset) {
  return dcn_(feature, offset);
}

namespace {

// L_RE = mean ||I_t - Re(F^)||^2 of one source's reconstruction.
torch::Tensor reconstruction_error(const torch::Tensor& reconstructed,
                                   const torch::Tensor& image_ref) {
  return (reconstructed - image_ref).pow(2).mean();
}

// L_DFA's terms for one source from its reconstruction and its aligned depth feature.
DfaTerms dfa_terms(const torch::Tensor& reconstructed, const torch::Tensor& image_ref,
                   const torch::Tensor& depth_feature_ref, const torch::Tensor& aligned,
                   bool normalise) {
  DfaTerms t;
  t.re = reconstruction_error(reconstructed, image_ref);
  t.df = (depth_feature_ref - aligned).pow(2).mean();
  if (normalise) {
    // Per-channel spatial variance of each side: what alignment has to explain.
    auto spatial_var = [](const torch::Tensor& f) { return f.flatten(2).var(2, false).mean(); };
    t.df = t.df / (0.5 * (spatial_var(depth_feature_ref) + spatial_var(aligned)) + 1e-4);
  }
  t.dfa = t.re + t.df;
  return t;
}

}  // namespace

torch::Tensor OffsetNetImpl::reconstruction_loss(const torch::Tensor& image_ref,
                                                 const torch::Tensor& image_src) {
  const AlignmentOutput a = align(extract(image_src), extract(image_ref));
  return reconstruction_error(a.reconstructed, image_ref);
}

DfaTerms OffsetNetImpl::dfa_loss(const torch::Tensor& image_ref, const torch::Tensor& image_src,
                                 const torch::Tensor& depth_feature_ref,
                                 const torch::Tensor& depth_feature_src, bool normalise) {
  const AlignmentOutput a = align(extract(image_src), extract(image_ref));
  return dfa_terms(a.reconstructed, image_ref, depth_feature_ref,
                   deform(depth_feature_src, a.offset), normalise);
}

AlignmentOutput OffsetNetImpl::align_sources(const torch::Tensor& image_ref,
                                             const std::vector<torch::Tensor>& image_src,
                                             InputMemo<torch::Tensor>* memo) {
  TORCH_CHECK(!image_src.empty(), "OffsetNet: no source frames");
  const int64_t b = image_ref.size(0), n = int64_t(image_src.size());
  std::vector<torch::Tensor> images{image_ref};
  images.insert(images.end(), image_src.begin(), image_src.end());
  // Features of the images the memo knows from it; the others in one extraction.
  auto extract_all = [&](const std::vector<torch::Tensor>& todo) {
    const torch::Tensor fresh = extract(todo.size() == 1 ? todo[0] : torch::cat(todo, 0));
    std::vector<torch::Tensor> r;
    for (int64_t k = 0; k < int64_t(todo.size()); ++k) r.push_back(fresh.narrow(0, k * b, b));
    return r;
  };
  const std::vector<torch::Tensor> features = recall_or_compute(memo, images, extract_all);
  const torch::Tensor ref = features[0];
  const torch::Tensor src =
      n == 1 ? features[1]
             : torch::cat(std::vector<torch::Tensor>(features.begin() + 1, features.end()), 0);
  return align(src, n == 1 ? ref : ref.repeat({n, 1, 1, 1}));
}

std::vector<torch::Tensor> OffsetNetImpl::reconstruction_losses(
    const torch::Tensor& image_ref, const std::vector<torch::Tensor>& image_src,
    InputMemo<torch::Tensor>* memo) {
  std::vector<torch::Tensor> re;
  if (!switches().shared_forwards) {
    for (const auto& src : image_src) re.push_back(reconstruction_loss(image_ref, src));
    return re;
  }
  const AlignmentOutput a = align_sources(image_ref, image_src, memo);
  const int64_t b = image_ref.size(0);
  for (size_t k = 0; k < image_src.size(); ++k) {
    re.push_back(reconstruction_error(a.reconstructed.narrow(0, int64_t(k) * b, b), image_ref));
  }
  return re;
}

std::vector<DfaTerms> OffsetNetImpl::dfa_losses(const torch::Tensor& image_ref,
                                                const std::vector<torch::Tensor>& image_src,
                                                const torch::Tensor& depth_feature_ref,
                                                const std::vector<torch::Tensor>& depth_feature_src,
                                                bool normalise, InputMemo<torch::Tensor>* memo) {
  TORCH_CHECK(image_src.size() == depth_feature_src.size(),
              "OffsetNet: one depth feature per source frame");
  std::vector<DfaTerms> terms;
  if (!switches().shared_forwards) {
    for (size_t k = 0; k < image_src.size(); ++k) {
      terms.push_back(
          dfa_loss(image_ref, image_src[k], depth_feature_ref, depth_feature_src[k], normalise));
    }
    return terms;
  }
  const AlignmentOutput a = align_sources(image_ref, image_src, memo);
  const torch::Tensor aligned = deform(
      depth_feature_src.size() == 1 ? depth_feature_src[0] : torch::cat(depth_feature_src, 0),
      a.offset);
  const int64_t b = image_ref.size(0);
  for (size_t k = 0; k < image_src.size(); ++k) {
    const int64_t at = int64_t(k) * b;
    terms.push_back(dfa_terms(a.reconstructed.narrow(0, at, b), image_ref, depth_feature_ref,
                              aligned.narrow(0, at, b), normalise));
  }
  return terms;
}

}  // namespace core
}  // namespace rcvc_depth
