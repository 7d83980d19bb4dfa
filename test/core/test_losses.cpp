// The baseline losses and VDA / L_pc, as numbers: the paper's properties, the fast VDA
// against the literal reference, and the straight-through gradient doing its job.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/threads.h"
#include "support/tensor_support.h"

using namespace rcvc_depth::core;

namespace {

using rcvc_test::max_abs;

// A small metric grid: cells of 1 m on [0, nx) x [0, ny) x [0, nz).
VoxelGridConfig metric_grid(int64_t nx, int64_t ny, int64_t nz) {
  VoxelGridConfig c;
  c.nx = nx;
  c.ny = ny;
  c.nz = nz;
  c.adaptive = false;
  c.smoothing = 1e-6;  // these clouds have a handful of points: keep the KL near exact
  c.metric_min = {0.0, 0.0, 0.0};
  c.metric_max = {double(nx), double(ny), double(nz)};
  return c;
}

// Points at random cell centres of a metric grid: [1, 3, n].
torch::Tensor cell_centres(int64_t n, const VoxelGridConfig& c, int seed) {
  torch::manual_seed(seed);
  torch::Tensor x = torch::randint(0, c.nx, {n}).to(torch::kFloat32) + 0.5;
  torch::Tensor y = torch::randint(0, c.ny, {n}).to(torch::kFloat32) + 0.5;
  torch::Tensor z = torch::randint(0, c.nz, {n}).to(torch::kFloat32) + 0.5;
  return torch::stack({x, y, z}, 0).unsqueeze(0);
}

}  // namespace

TEST(Photometric, SsimOfAnImageWithItselfIsZero) {
  torch::manual_seed(0);
  torch::Tensor x = torch::rand({2, 3, 24, 40});
  EXPECT_LE(ssim(x, x).abs().max().item<double>(), 1e-6);
  EXPECT_LE(reprojection_loss(x, x).abs().max().item<double>(), 1e-6);
  EXPECT_GT(ssim(x, torch::rand({2, 3, 24, 40})).mean().item<double>(), 0.2);
}

// ssim's 3x3 means are sums of shifted views (faster than LibTorch's avg_pool2d): its map
// and both gradients equal those of the plain formula with avg_pool2d, written out here,
// on images in [0, 1] and in channels-last layout (as the training path gives them).
TEST(Photometric, SsimEqualsTheAvgPoolFormulaWithItsGradients) {
  auto reference = [](const torch::Tensor& x, const torch::Tensor& y) {
    namespace F = torch::nn::functional;
    const auto pad = F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReflect);
    const torch::Tensor xp = F::pad(x, pad), yp = F::pad(y, pad);
    auto pool = [](const torch::Tensor& t) { return torch::avg_pool2d(t, 3, 1); };
    const torch::Tensor mx = pool(xp), my = pool(yp);
    const torch::Tensor sx = pool(xp * xp) - mx * mx, sy = pool(yp * yp) - my * my;
    const torch::Tensor sxy = pool(xp * yp) - mx * my;
    const torch::Tensor n = (2 * mx * my + 0.01 * 0.01) * (2 * sxy + 0.03 * 0.03);
    const torch::Tensor d = (mx * mx + my * my + 0.01 * 0.01) * (sx + sy + 0.03 * 0.03);
    return torch::clamp((1 - n / d) / 2, 0, 1);
  };
  torch::manual_seed(3);
  for (bool channels_last : {false, true}) {
    const auto layout =
        channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
    const torch::Tensor x0 = torch::rand({2, 3, 30, 52}).contiguous(layout);
    const torch::Tensor y0 = (0.7 * x0 + 0.3 * torch::rand({2, 3, 30, 52})).contiguous(layout);
    const torch::Tensor w = torch::rand({2, 3, 30, 52});  // weights of the pixels' errors
    double worst_map = 0, worst_grad = 0;
    std::vector<torch::Tensor> grads[2];
    for (int r = 0; r < 2; ++r) {
      torch::Tensor x = x0.clone().requires_grad_(), y = y0.clone().requires_grad_();
      const torch::Tensor m = r == 0 ? ssim(x, y) : reference(x, y);
      (m * w).sum().backward();
      grads[r] = {m.detach(), x.grad(), y.grad()};
    }
    worst_map = (grads[0][0] - grads[1][0]).abs().max().item<double>();
    for (int k : {1, 2}) {
      worst_grad = std::max(
          worst_grad,
          ((grads[0][k] - grads[1][k]).abs().max() / grads[1][k].abs().max()).item<double>());
    }
    std::printf("channels-last %d: ssim map max |diff| %.3g, gradients max |diff| / max %.3g\n",
                int(channels_last), worst_map, worst_grad);
    // float32's E[x^2] - mu^2 in both (the reference test measures ~3e-6 of it).
    EXPECT_LE(worst_map, 2e-5);
    EXPECT_LE(worst_grad, 1e-4);
    EXPECT_GT(grads[1][0].mean().item<double>(), 0.05);  // not a trivial pair
  }
}

// reprojection_loss where no gradient is needed runs in one pass over the pixels; it equals
// the composite (ssim and the channel means, switches().one_pass_reprojection off) at odd
// sizes, the smallest one reflection allows, one and three channels, batch 2 and a
// channels-last input; with a gradient wanted the composite runs (and gives one).
TEST(Photometric, OnePassReprojectionEqualsTheComposite) {
  torch::manual_seed(5);
  struct Case {
    int64_t b, c, h, w;
    bool channels_last;
  };
  double worst = 0;
  for (const Case& k :
       {Case{1, 3, 96, 320, false}, Case{2, 3, 13, 17, false}, Case{1, 1, 31, 45, false},
        Case{1, 3, 2, 2, false}, Case{2, 3, 24, 80, true}}) {
    torch::Tensor pred = torch::rand({k.b, k.c, k.h, k.w});
    torch::Tensor target = (0.6 * pred + 0.4 * torch::rand({k.b, k.c, k.h, k.w}));
    if (k.channels_last) {
      pred = pred.contiguous(torch::MemoryFormat::ChannelsLast);
      target = target.contiguous(torch::MemoryFormat::ChannelsLast);
    }
    const torch::Tensor fast = reprojection_loss(pred, target);
    switches().one_pass_reprojection = false;
    const torch::Tensor composite = reprojection_loss(pred, target);
    switches().one_pass_reprojection = true;
    ASSERT_EQ(fast.sizes(), composite.sizes());
    const double d = max_abs(fast, composite);
    std::printf("%ldx%ldx%ldx%ld%s: one pass vs composite max |diff| %.3g (mean %.3f)\n", long(k.b),
                long(k.c), long(k.h), long(k.w), k.channels_last ? " cl" : "", d,
                composite.mean().item<double>());
    EXPECT_LE(d, 1e-5);
    worst = std::max(worst, d);
  }
  EXPECT_GT(worst, 0.0);  // the two are different code

  torch::Tensor pred = torch::rand({1, 3, 8, 10}).requires_grad_();
  const torch::Tensor target = torch::rand({1, 3, 8, 10});
  reprojection_loss(pred, target).sum().backward();
  ASSERT_TRUE(pred.grad().defined());
  EXPECT_GT(pred.grad().abs().sum().item<double>(), 0.0);
}

// The library's own row-parallel kernels (the one-pass reprojection error here, f_dc's
// columns, the decoder's padded-input gather) split their rows with at::parallel_for,
// which is inline in ATen's headers and parallel only where the library is compiled with
// OpenMP.
TEST(Threads, ParallelForOfTheLibrarySplitsOverTheConfiguredThreads) {
  const int before = configure_threads(0);
  EXPECT_EQ(configure_threads(2), 2);
  EXPECT_EQ(parallel_for_threads(64), 2);
  EXPECT_EQ(parallel_for_threads(1), 1);  // one item: one thread
  EXPECT_EQ(configure_threads(1), 1);
  EXPECT_EQ(parallel_for_threads(64), 1);
  configure_threads(before);
}

TEST(Photometric, SmoothnessOfConstantDisparityIsZero) {
  torch::Tensor img = torch::rand({2, 3, 24, 40});
  EXPECT_EQ(smoothness_loss(torch::full({2, 1, 24, 40}, 0.3), img).item<double>(), 0.0);
  // A disparity step costs less where the image has an edge (e^{-|dI|}).
  torch::Tensor disp = torch::full({1, 1, 8, 8}, 0.2);
  disp.slice(3, 4, 8).fill_(0.4);
  torch::Tensor flat = torch::full({1, 3, 8, 8}, 0.5);
  torch::Tensor edge = flat.clone();
  edge.slice(3, 4, 8).fill_(1.0);
  const double on_flat = smoothness_loss(disp, flat).item<double>();
  const double on_edge = smoothness_loss(disp, edge).item<double>();
  EXPECT_NEAR(on_edge / on_flat, std::exp(-0.5), 1e-5);
}

TEST(Photometric, IdentityPoseWarpReturnsTheImageForAnyDepth) {
  torch::manual_seed(1);
  torch::Tensor img = torch::rand({2, 3, 24, 40});
  torch::Tensor depth = 0.5 + 50 * torch::rand({2, 1, 24, 40});
  torch::Tensor K = intrinsics_matrix(23.2, 46.1, 20.0, 12.0, 2);
  torch::Tensor T = torch::eye(4).unsqueeze(0).repeat({2, 1, 1});
  EXPECT_LE(max_abs(warp_to_target(img, depth, K, T), img), 1e-5);
}

TEST(Photometric, MinimumOverSourcesAndAutomasking) {
  torch::manual_seed(2);
  torch::Tensor target = torch::rand({1, 3, 16, 16});
  torch::Tensor good = target.clone(), bad = torch::rand({1, 3, 16, 16});
  // Without automasking the per-pixel minimum picks the perfect source.
  PhotometricResult r = photometric_loss(target, {bad, good}, {});
  EXPECT_LE(r.loss.item<double>(), 1e-6);
  // A source identical to the target before warping (a static camera) is masked out:
  // the identity reprojection wins everywhere.
  r = photometric_loss(target, {bad}, {good});
  EXPECT_EQ(r.automask.sum().item<int64_t>(), 0);
  EXPECT_LE(r.loss.item<double>(), 1e-4);
  EXPECT_GT(r.reprojection.mean().item<double>(), 0.1);
}

TEST(VdaLoss, IdenticalCloudsCostNothing) {
  torch::manual_seed(3);
  torch::Tensor p =
      torch::randn({2, 3, 5000}) * torch::tensor({10.0f, 1.5f, 20.0f}).view({1, 3, 1});
  p.select(1, 2).add_(25.0);
  EXPECT_EQ(vda_loss(p, p).item<double>(), 0.0);
}

TEST(VdaLoss, SmallMotionInsideVoxelCostsNothingWhilePointCloudLossDoesNot) {
  const VoxelGridConfig g = metric_grid(8, 6, 10);
  torch::Tensor p = cell_centres(2000, g, 4);
  // Every point moves by up to 0.4 of a cell: none crosses a voxel boundary.
  torch::Tensor moved = p + 0.8 * (torch::rand_like(p) - 0.5);
  EXPECT_EQ(vda_loss(p, moved, g).item<double>(), 0.0);
  EXPECT_GT(point_cloud_loss(p, moved).item<double>(), 0.25);  // mean |dx|+|dy|+|dz| ~ 0.3
}

TEST(VdaLoss, GrowsWhenABlockOfPointsMovesAcrossVoxels) {
  const VoxelGridConfig g = metric_grid(8, 6, 10);
  torch::Tensor p = cell_centres(4000, g, 5);
  double last = 0.0;
  for (int64_t block : {400, 1000, 2000}) {
    torch::Tensor moved = p.clone();
    moved.slice(2, 0, block).select(1, 2).add_(3.0);  // 3 cells along z
    const double v = vda_loss(p, moved, g).item<double>();
    EXPECT_GT(v, last + 1e-3) << block;
    last = v;
  }
}

TEST(VdaLoss, IsKlOfFrameTAgainstTheWarpedSource) {
  const VoxelGridConfig g = metric_grid(4, 1, 1);
  // rho_t = (0.5, 0.5, 0, 0) from 4 points, rho_s = (0.25, 0.25, 0.25, 0.25).
  torch::Tensor t =
      torch::tensor({{0.5f, 0.5f, 1.5f, 1.5f}, {0.5f, 0.5f, 0.5f, 0.5f}, {0.5f, 0.5f, 0.5f, 0.5f}})
          .unsqueeze(0);
  torch::Tensor s =
      torch::tensor({{0.5f, 1.5f, 2.5f, 3.5f}, {0.5f, 0.5f, 0.5f, 0.5f}, {0.5f, 0.5f, 0.5f, 0.5f}})
          .unsqueeze(0);
  // rho~ = (C + a) / (n + a N), a = smoothing * 4 / 4: rho~_t = (2 + a, 2 + a, a, a) /
  // (4 + 4a), rho~_s uniform.
  const double a = g.smoothing, n = 4 + 4 * a;
  const double hi = (2 + a) / n, lo = a / n;
  const double expected = 2 * hi * std::log(hi / 0.25) + 2 * lo * std::log(lo / 0.25);
  EXPECT_NEAR(vda_loss(t, s, g).item<double>(), expected, 1e-6);  // KL(rho_t || rho_s) = log 2
  // The other direction is a different number (KL is not symmetric).
  EXPECT_GT(std::abs(vda_loss(s, t, g).item<double>() - expected), 1.0);
}

TEST(VdaLoss, SmoothedKlIsADivergenceWithBoundedEmptyCellTerms) {
  // Counts of 2 clouds over 6 cells; the source misses cell 0, which holds 10 of frame
  // t's 20 points. rho~ = (C + a) / (n + 6a), a = smoothing * 20 / 6.
  torch::Tensor ct = torch::tensor({{10.f, 4.f, 3.f, 2.f, 1.f, 0.f}});
  torch::Tensor cs = torch::tensor({{0.f, 8.f, 6.f, 3.f, 2.f, 1.f}});
  for (double smoothing : {0.5, 5.0}) {
    const double a = smoothing * 20.0 / 6.0;
    double expected = 0;
    for (int j = 0; j < 6; ++j) {
      const double pt = (ct[0][j].item<double>() + a) / (20 + 6 * a);
      const double ps = (cs[0][j].item<double>() + a) / (20 + 6 * a);
      expected += pt * std::log(pt / ps);
    }
    EXPECT_NEAR(kl_from_counts(ct, cs, smoothing).item<double>(), expected, 1e-6);
    EXPECT_NEAR(kl_from_counts(ct, ct, smoothing).item<double>(), 0.0, 1e-7);
    // Any other source distribution scores higher than the right one (a divergence).
    for (int trial = 0; trial < 20; ++trial) {
      torch::Tensor other = torch::randint(0, 10, {1, 6}).to(torch::kFloat32);
      EXPECT_GE(kl_from_counts(ct, other, smoothing).item<double>(), -1e-7);
    }
  }
  // More smoothing: the empty source cell weighs less.
  EXPECT_LT(kl_from_counts(ct, cs, 5.0).item<double>(), kl_from_counts(ct, cs, 0.5).item<double>());
  EXPECT_THROW(kl_from_counts(ct, cs, 0.0), c10::Error);
}

TEST(VdaLoss, PointsOutsideTheGridAreDroppedFromBothCounts) {
  const VoxelGridConfig g = metric_grid(4, 4, 4);
  torch::Tensor p = cell_centres(500, g, 6);
  torch::Tensor extra = torch::full({1, 3, 100}, 50.0f);  // far outside
  torch::Tensor with = torch::cat({p, extra}, 2);
  const VoxelBounds b = voxel_bounds(p, g);
  const torch::Tensor c1 = voxel_counts(voxel_coordinates(p, b, g), g);
  const torch::Tensor c2 = voxel_counts(voxel_coordinates(with, b, g), g);
  EXPECT_EQ(max_abs(c1, c2), 0.0);
  EXPECT_EQ(c1.sum().item<double>(), 500.0);
}

TEST(VdaLoss, FastEqualsReferenceExactlyAndGradientsWithin1e5) {
  for (bool adaptive : {false, true}) {
    VoxelGridConfig g = metric_grid(6, 5, 7);
    g.adaptive = adaptive;
    torch::manual_seed(adaptive ? 8 : 7);
    torch::Tensor base =
        torch::rand({2, 3, 300}) * torch::tensor({6.0f, 5.0f, 7.0f}).view({1, 3, 1});
    torch::Tensor pt = base.clone().requires_grad_(true);
    torch::Tensor ps = (base + 0.7 * torch::randn_like(base)).requires_grad_(true);
    torch::Tensor fast = vda_loss(pt, ps, g);
    fast.backward();
    const torch::Tensor gt_fast = pt.grad().clone(), gs_fast = ps.grad().clone();
    pt.grad().zero_();
    ps.grad().zero_();
    torch::Tensor ref = vda_loss_reference(pt, ps, g);
    ref.backward();
    EXPECT_GT(ref.item<double>(), 0.01);
    EXPECT_EQ(fast.item<double>(), ref.item<double>()) << "adaptive " << adaptive;
    EXPECT_GT(gs_fast.abs().max().item<double>(), 1e-4);
    EXPECT_LE(max_abs(gs_fast, ps.grad()), 1e-5) << "adaptive " << adaptive;
    EXPECT_LE(max_abs(gt_fast, pt.grad()), 1e-5) << "adaptive " << adaptive;
  }
}

TEST(VdaLoss, GradientDescentOnPointPositionsLowersIt) {
  VoxelGridConfig g = metric_grid(8, 6, 10);
  g.smoothing = 0.2;  // about one point a voxel here (6 points per voxel on average)
  torch::Tensor pt = cell_centres(3000, g, 9);
  // The source cloud: a third of the points pushed 0.7 cells along x, into the next
  // voxel (the straight-through gradient reaches one neighbouring cell per axis).
  torch::Tensor init = pt.clone();
  init.slice(2, 0, 1000).select(1, 0).add_(0.7);
  torch::Tensor ps = init.clone().requires_grad_(true);
  torch::optim::SGD opt({ps}, torch::optim::SGDOptions(200.0));
  const double before = vda_loss(pt, ps, g).item<double>();
  for (int i = 0; i < 200; ++i) {
    opt.zero_grad();
    torch::Tensor l = vda_loss(pt, ps, g);
    l.backward();
    opt.step();
  }
  const double after = vda_loss(pt, ps, g).item<double>();
  std::printf("VDA under gradient descent on the points: %.4f -> %.4f\n", before, after);
  EXPECT_GT(before, 0.01);
  EXPECT_LT(after, 0.4 * before);
}
