#include "rcvc_depth/core/losses/photometric.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/switches.h"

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

namespace {

// Reflection at the border (F::pad kReflect by one pixel): -1 -> 1, n -> n - 2.
inline int64_t reflect(int64_t i, int64_t n) { return i < 0 ? -i : (i >= n ? 2 * n - 2 - i : i); }

// reprojection_loss in one pass over the pixels, for inputs no gradient has to reach
// (the consistency and the guard's evaluation; the identity reprojection in training):
// per image row, each channel's 3-row sums of x, y, x^2, y^2, xy over the reflected
// rows, then the 3-column sums and SSIM per pixel, in float as the composite. The
// composite (ssim, then the means) takes ~20 operators and 8 full-size temporaries per
// reprojection; the values differ by rounding.
torch::Tensor reprojection_loss_one_pass(const torch::Tensor& pred_in,
                                         const torch::Tensor& target_in) {
  const torch::Tensor pred = pred_in.contiguous(), target = target_in.contiguous();
  const int64_t B = pred.size(0), C = pred.size(1), H = pred.size(2), W = pred.size(3);
  torch::Tensor out = torch::empty({B, 1, H, W}, pred.options());
  const float* P = pred.data_ptr<float>();
  const float* T = target.data_ptr<float>();
  float* O = out.data_ptr<float>();
  const float c1 = float(kSsimC1), c2 = float(kSsimC2), ninth = 1.0f / 9.0f;
  const float w_ssim = float(kSsimWeight) / float(C), w_l1 = float(1.0 - kSsimWeight) / float(C);
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(1, W * C));
  at::parallel_for(0, B * H, grain, [&](int64_t r0, int64_t r1) {
    // Column sums over the three rows, with one reflected column on each side.
    std::vector<float> sx(W + 2), sy(W + 2), sxx(W + 2), syy(W + 2), sxy(W + 2);
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / H, y = r % H;
      const int64_t rows[3] = {reflect(y - 1, H), y, reflect(y + 1, H)};
      float* o = O + (b * H + y) * W;
      std::fill(o, o + W, 0.0f);
      for (int64_t c = 0; c < C; ++c) {
        const float* p = P + (b * C + c) * H * W;
        const float* t = T + (b * C + c) * H * W;
        for (int64_t x = 0; x < W; ++x) {
          float ax = 0, ay = 0, axx = 0, ayy = 0, axy = 0;
          for (int64_t k = 0; k < 3; ++k) {
            const float u = p[rows[k] * W + x], v = t[rows[k] * W + x];
            ax += u;
            ay += v;
            axx += u * u;
            ayy += v * v;
            axy += u * v;
          }
          sx[x + 1] = ax;
          sy[x + 1] = ay;
          sxx[x + 1] = axx;
          syy[x + 1] = ayy;
          sxy[x + 1] = axy;
        }
        for (auto* v : {&sx, &sy, &sxx, &syy, &sxy}) {
          (*v)[0] = (*v)[reflect(-1, W) + 1];
          (*v)[W + 1] = (*v)[reflect(W, W) + 1];
        }
        for (int64_t x = 0; x < W; ++x) {
          const float mx = (sx[x] + sx[x + 1] + sx[x + 2]) * ninth;
          const float my = (sy[x] + sy[x + 1] + sy[x + 2]) * ninth;
          const float vx = (sxx[x] + sxx[x + 1] + sxx[x + 2]) * ninth - mx * mx;
          const float vy = (syy[x] + syy[x + 1] + syy[x + 2]) * ninth - my * my;
          const float cxy = (sxy[x] + sxy[x + 1] + sxy[x + 2]) * ninth - mx * my;
          const float n = (2 * mx * my + c1) * (2 * cxy + c2);
          const float d = (mx * mx + my * my + c1) * (vx + vy + c2);
          const float s = std::min(std::max((1 - n / d) * 0.5f, 0.0f), 1.0f);
          o[x] += w_ssim * s + w_l1 * std::abs(t[y * W + x] - p[y * W + x]);
        }
      }
    }
  });
  return out;
}

}  // namespace

torch::Tensor reprojection_loss(const torch::Tensor& pred, const torch::Tensor& target) {
  const bool no_gradient =
      !torch::GradMode::is_enabled() || (!pred.requires_grad() && !target.requires_grad());
  if (no_gradient && switches().one_pass_reprojection && pred.dim() == 4 &&
      pred.sizes() == target.sizes() && pred.device().is_cpu() && target.device().is_cpu() &&
      pred.scalar_type() == torch::kFloat && target.scalar_type() == torch::kFloat &&
      pred.size(2) >= 2 && pred.size(3) >= 2) {
    return reprojection_loss_one_pass(pred, target);
  }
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
