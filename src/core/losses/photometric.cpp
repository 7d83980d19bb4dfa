#include "rcvc_depth/core/losses/photometric.h"

#include "rcvc_depth/core/camera.h"

namespace rcvc_depth {
namespace core {

namespace F = torch::nn::functional;

namespace {

// avg_pool2d(t, 3, 1) as the sum of shifted views, rows then columns: LibTorch 1.13's
// avg_pool2d runs a scalar loop per output on NCHW maps (2.0 ms on [1, 3, 98, 322] here,
// against 0.5 ms for these five vectorised additions, Debian's PyTorch 1.13, 2 threads).
// The same means up to rounding (the order of the nine additions; ~2e-7); autograd
// through the views as through any slicing.
torch::Tensor mean3x3(const torch::Tensor& t) {
  const int64_t h = t.size(-2) - 2, w = t.size(-1) - 2;
  const torch::Tensor rows = t.narrow(-1, 0, w) + t.narrow(-1, 1, w) + t.narrow(-1, 2, w);
  return (rows.narrow(-2, 0, h) + rows.narrow(-2, 1, h) + rows.narrow(-2, 2, h)) * (1.0 / 9.0);
}

}  // namespace

torch::Tensor ssim(const torch::Tensor& x, const torch::Tensor& y) {
  const auto pad = F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReflect);
  const torch::Tensor xp = F::pad(x, pad), yp = F::pad(y, pad);
  auto pool = [](const torch::Tensor& t) { return mean3x3(t); };
  const torch::Tensor mu_x = pool(xp), mu_y = pool(yp);
  const torch::Tensor sigma_x = pool(xp * xp) - mu_x * mu_x;
  const torch::Tensor sigma_y = pool(yp * yp) - mu_y * mu_y;
  const torch::Tensor sigma_xy = pool(xp * yp) - mu_x * mu_y;
  const torch::Tensor n = (2 * mu_x * mu_y + kSsimC1) * (2 * sigma_xy + kSsimC2);
  const torch::Tensor d = (mu_x * mu_x + mu_y * mu_y + kSsimC1) * (sigma_x + sigma_y + kSsimC2);
  return torch::clamp((1 - n / d) / 2, 0, 1);
}

torch::Tensor reprojection_loss(const torch::Tensor& pred, const torch::Tensor& target) {
  const torch::Tensor l1 = (target - pred).abs().mean(1, true);
  const torch::Tensor s = ssim(pred, target).mean(1, true);
  return kSsimWeight * s + (1 - kSsimWeight) * l1;
}

torch::Tensor smoothness_loss(const torch::Tensor& disp, const torch::Tensor& image) {
  const torch::Tensor mean = disp.mean({2, 3}, true);
  const torch::Tensor d = disp / (mean + 1e-7);
  using torch::indexing::None;
  using torch::indexing::Slice;
  const torch::Tensor gdx =
      (d.index({"...", Slice(0, -1)}) - d.index({"...", Slice(1, None)})).abs();
  const torch::Tensor gdy =
      (d.index({"...", Slice(0, -1), Slice()}) - d.index({"...", Slice(1, None), Slice()})).abs();
  const torch::Tensor gix =
      (image.index({"...", Slice(0, -1)}) - image.index({"...", Slice(1, None)}))
          .abs()
          .mean(1, true);
  const torch::Tensor giy =
      (image.index({"...", Slice(0, -1), Slice()}) - image.index({"...", Slice(1, None), Slice()}))
          .abs()
          .mean(1, true);
  return (gdx * torch::exp(-gix)).mean() + (gdy * torch::exp(-giy)).mean();
}

torch::Tensor warp_to_target(const torch::Tensor& source, const torch::Tensor& depth,
                             const torch::Tensor& K, const torch::Tensor& T) {
  const int64_t h = depth.size(2), w = depth.size(3);
  const torch::Tensor points = backproject_depth(depth, torch::inverse(K));
  const torch::Tensor grid = project_points(points, K, T, h, w);
  return F::grid_sample(source, grid,
                        F::GridSampleFuncOptions()
                            .mode(torch::kBilinear)
                            .padding_mode(torch::kBorder)
                            .align_corners(true));
}

torch::Tensor identity_reprojection(const torch::Tensor& target,
                                    const std::vector<torch::Tensor>& sources) {
  TORCH_CHECK(!sources.empty(), "identity_reprojection: need at least one source");
  std::vector<torch::Tensor> ident;
  for (const auto& s : sources) ident.push_back(reprojection_loss(s, target));
  // Monodepth2 breaks ties between identical candidates with 1e-5 noise; a constant
  // 1e-5 does the same (ties go to the warped source) and keeps training deterministic.
  return std::get<0>(torch::cat(ident, 1).min(1, true)) + 1e-5;
}

PhotometricResult photometric_loss_with_identity(const torch::Tensor& target,
                                                 const std::vector<torch::Tensor>& warped,
                                                 const torch::Tensor& identity) {
  TORCH_CHECK(!warped.empty(), "photometric_loss: need at least one warped source");
  std::vector<torch::Tensor> reproj;
  for (const auto& w : warped) reproj.push_back(reprojection_loss(w, target));
  PhotometricResult r;
  r.reprojection = std::get<0>(torch::cat(reproj, 1).min(1, true));
  if (!identity.defined()) {
    r.min_error = r.reprojection;
    r.automask = torch::ones_like(r.reprojection, torch::kBool);
  } else {
    auto [best, idx] = torch::cat({identity, r.reprojection}, 1).min(1, true);
    r.min_error = best;
    r.automask = idx > 0;
  }
  r.loss = r.min_error.mean();
  return r;
}

PhotometricResult photometric_loss(const torch::Tensor& target,
                                   const std::vector<torch::Tensor>& warped,
                                   const std::vector<torch::Tensor>& sources) {
  return photometric_loss_with_identity(
      target, warped, sources.empty() ? torch::Tensor() : identity_reprojection(target, sources));
}

}  // namespace core
}  // namespace rcvc_depth
