// The losses' values against independent references (issue 20): the Monodepth2 photometric
// loss, auto-masking and smoothness (test/python/photometric_reference.py, float64 numpy from
// Monodepth2's published definitions), the multi-scale objective on a real DepthModel's
// disparities (the same script, --objective), and L_VDA's bounds, counts, KL and
// straight-through gradient (test/python/vda_reference.py, plain loops over points and
// cells). Nothing here reuses the code under test to make a reference.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/train/objective.h"
#include "rcvc_depth/core/threads.h"
#include "support/tensor_support.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

using rcvc_test::fresh_dir;
using rcvc_test::read_bytes;
using rcvc_test::run;

namespace {

using rcvc_test::max_abs;

// max |a - b| / max |b|.
double max_rel(const torch::Tensor& a, const torch::Tensor& b) {
  return max_abs(a, b) / std::max(b.abs().max().item<double>(), 1e-30);
}

std::string python(const std::string& script) {
  return std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR + "/test/python/" + script;
}

// One case's tensors "caseN.<name>" of a reference file.
struct Case {
  const Checkpoint* ref;
  std::string prefix;
  torch::Tensor operator()(const std::string& name) const {
    const torch::Tensor* t = ref->find(prefix + name);
    if (!t) ADD_FAILURE() << "reference lacks " << prefix << name;
    return t ? *t : torch::Tensor();
  }
  bool has(const std::string& name) const { return ref->find(prefix + name) != nullptr; }
};

std::vector<torch::Tensor> split_first(const torch::Tensor& t) {
  std::vector<torch::Tensor> v;
  for (int64_t i = 0; i < t.size(0); ++i) v.push_back(t[i]);
  return v;
}

// A reference script run once per test suite into its own folder.
class ScriptFixture : public ::testing::Test {
 protected:
  static void run_script(const std::string& name, const std::string& script, fs::path* dir,
                         int* rc) {
    *dir = fresh_dir(name);
    *rc = run(python(script) + " --out " + dir->string() + " --seed 0", *dir / "reference.log");
  }
};

}  // namespace

// --------------------------------------------------------------------------
// SSIM, reprojection, photometric loss with auto-masking, smoothness

class PhotometricReference : public ScriptFixture {
 protected:
  static void SetUpTestSuite() { run_script("loss_ref_ph", "photometric_reference.py", &dir_, &rc_); }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override { ASSERT_EQ(rc_, 0) << read_bytes(dir_ / "reference.log"); }
  static fs::path dir_;
  static int rc_;
};
fs::path PhotometricReference::dir_;
int PhotometricReference::rc_ = -1;

TEST_F(PhotometricReference, SsimReprojectionMinimumAutomaskAndSmoothnessMatchMonodepth2) {
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "cases.rcvc").string());
  int cases = 0;
  double worst_map = 0, worst_scalar = 0;
  for (;; ++cases) {
    const Case c{&ref, "case" + std::to_string(cases) + "."};
    if (!c.has("target")) break;
    const torch::Tensor target = c("target");
    const std::vector<torch::Tensor> warped = split_first(c("warped")),
                                     sources = split_first(c("sources"));
    const std::string p = c.prefix;

    const double d_ssim = max_abs(ssim(warped[0], target), c("ssim"));
    double d_rep = 0;
    for (size_t k = 0; k < warped.size(); ++k) {
      d_rep = std::max(d_rep, max_abs(reprojection_loss(warped[k], target), c("reprojection")[k]));
    }
    const double d_ident = max_abs(identity_reprojection(target, sources), c("identity"));
    const PhotometricResult r = photometric_loss(target, warped, sources);
    const double d_min = max_abs(r.min_error, c("min_error"));
    const double d_loss = std::abs(r.loss.item<double>() - c("loss").item<double>());
    const double d_nomask = std::abs(photometric_loss(target, warped, {}).loss.item<double>() -
                                     c("loss_nomask").item<double>());
    // Auto-masking: the same pixels kept, but for float32 near-ties.
    const torch::Tensor differs = r.automask.to(torch::kFloat) != c("automask");
    const int64_t n_differ = differs.sum().item<int64_t>();
    const double tie = n_differ ? c("margin").masked_select(differs).max().item<double>() : 0.0;
    const double d_smooth =
        std::abs(smoothness_loss(c("disp"), c("image")).item<double>() - c("smoothness").item<double>());
    std::cout << p << " " << target.sizes() << ": max |diff| ssim " << d_ssim << ", reprojection "
              << d_rep << ", identity " << d_ident << ", min_error " << d_min << "; loss "
              << d_loss << ", without masking " << d_nomask << ", smoothness " << d_smooth
              << "; automask differs at " << n_differ << " pixels (ties within " << tie << ")"
              << std::endl;
    // Per pixel float32 shows in SSIM's E[x^2] - mu^2 (measured <= 3.6e-6); the means are
    // within 1e-7 (bound 5e-7). C1 not squared, the 0.85/0.15 weights swapped or replicate
    // padding moved values by 1.6e-3 or more; a missing identity tie-break (1e-5) moved the
    // loss by 2e-6 to 9e-6 (docs/testing.md).
    EXPECT_LE(d_ssim, 1e-5) << p;
    EXPECT_LE(d_rep, 1e-5) << p;
    EXPECT_LE(d_ident, 1e-5) << p;
    EXPECT_LE(d_min, 1e-5) << p;
    EXPECT_LE(d_loss, 5e-7) << p;
    EXPECT_LE(d_nomask, 5e-7) << p;
    EXPECT_LE(d_smooth, 5e-7) << p;
    EXPECT_LE(tie, 1e-6) << p;
    // Both branches of the mask occur.
    const double kept = c("automask").mean().item<double>();
    EXPECT_GT(kept, 0.0) << p;
    EXPECT_LT(kept, 1.0) << p;
    worst_map = std::max({worst_map, d_ssim, d_rep, d_ident, d_min});
    worst_scalar = std::max({worst_scalar, d_loss, d_nomask, d_smooth});
  }
  EXPECT_GE(cases, 5);
  std::cout << "worst per-pixel |diff| " << worst_map << ", worst scalar |diff| " << worst_scalar
            << " over " << cases << " cases" << std::endl;
}

// --------------------------------------------------------------------------
// The multi-scale objective (L_ph + alpha L_sm over scales 0-3) on a DepthModel's output

TEST(ObjectiveReference, MultiScalePhotometricAndSmoothnessMatchMonodepth2) {
  configure_threads(0);
  torch::manual_seed(11);
  const int64_t B = 2, H = 64, W = 128;
  ModelCard card;
  card.width = W;
  card.height = H;
  DepthModel depth(card);
  PoseNet pose(18);
  Batch batch;
  for (int f : {-1, 0, 1}) {
    // Smooth random images: a warp moves them by whole structures, not pixel noise.
    batch.images[f] = torch::avg_pool2d(torch::rand({B, 3, H + 4, W + 4}), 5, 1).clamp(0, 1);
  }
  batch.K = intrinsics_matrix(0.58 * W, 1.92 * H, 0.5 * W, 0.5 * H, B);
  // Known motion target -> source: forward / backward 0.4 m, a little yaw and a different
  // motion per batch element.
  std::map<int, torch::Tensor> poses;
  for (int f : {-1, 1}) {
    torch::Tensor T = torch::eye(4).unsqueeze(0).repeat({B, 1, 1});
    for (int64_t b = 0; b < B; ++b) {
      const double yaw = 0.01 * f * (b + 1);
      T[b][0][0] = std::cos(yaw);
      T[b][0][2] = std::sin(yaw);
      T[b][2][0] = -std::sin(yaw);
      T[b][2][2] = std::cos(yaw);
      T[b][0][3] = 0.05 * b;
      T[b][2][3] = -0.4 * f;
    }
    poses[f] = T;
  }
  ObjectiveConfig cfg;
  cfg.use_dfa = false;
  cfg.use_vda = false;
  const LossTerms L = compute_objective(depth, pose, nullptr, batch, cfg, &poses);
  // The disparities it saw (train mode: batch statistics, so a second forward is the same).
  const DepthDecoderOutput out = depth.forward(batch.images.at(0));
  ASSERT_EQ(max_abs(out.disp.at(0), L.disp), 0.0);

  const fs::path dir = fresh_dir("loss_ref_objective");
  Checkpoint in;
  in.card = card;
  auto add = [&](const std::string& name, const torch::Tensor& t) {
    in.tensors.emplace_back(name, t.detach().contiguous());
  };
  add("image_m1", batch.images.at(-1));
  add("image_0", batch.images.at(0));
  add("image_p1", batch.images.at(1));
  add("K", batch.K);
  add("T_m1", poses.at(-1));
  add("T_p1", poses.at(1));
  for (int s : cfg.scales) add("disp_" + std::to_string(s), out.disp.at(s));
  add("min_depth", torch::tensor({card.min_depth}, torch::kFloat));
  add("max_depth", torch::tensor({card.max_depth}, torch::kFloat));
  add("alpha", torch::tensor({cfg.smoothness}, torch::kFloat));
  in.save((dir / "inputs.rcvc").string());
  ASSERT_EQ(run(python("photometric_reference.py") + " --objective " + (dir / "inputs.rcvc").string() +
                    " --out " + (dir / "reference.rcvc").string(),
                dir / "reference.log"),
            0)
      << read_bytes(dir / "reference.log");
  std::cout << read_bytes(dir / "reference.log");
  const Checkpoint ref = Checkpoint::load_tensors((dir / "reference.rcvc").string());
  const Case c{&ref, ""};
  const double ph = L.photometric.item<double>(), sm = L.smoothness.item<double>();
  const double d_ph = std::abs(ph - c("photometric").item<double>());
  const double d_sm = std::abs(sm - c("smoothness").item<double>());
  const double d_total = std::abs(L.total.item<double>() - c("total").item<double>());
  const double d_map = max_abs(L.error_map, c("error_map"));
  const double d_map_mean = (L.error_map - c("error_map")).abs().mean().item<double>();
  std::cout << "objective: photometric " << ph << " (|diff| " << d_ph << "), smoothness " << sm
            << " (|diff| " << d_sm << "), total |diff| " << d_total << "; scale-0 error map max |diff| "
            << d_map << ", mean " << d_map_mean << std::endl;
  EXPECT_LE(d_ph, 1e-6);
  EXPECT_LE(d_sm, 1e-6);
  EXPECT_LE(d_total, 1e-6);
  // Per pixel the float32 warp's sample positions (~1e-5 px at 128 px) show.
  EXPECT_LE(d_map, 1e-4);
  EXPECT_LE(d_map_mean, 1e-5);
  // Not trivial: the images differ, some pixels keep, some are masked.
  const double kept = c("automask").mean().item<double>();
  EXPECT_GT(kept, 0.05);
  EXPECT_LT(kept, 0.95);
  EXPECT_GT(sm, 1e-4);
  fs::remove_all(dir);
}

// --------------------------------------------------------------------------
// L_VDA: bounds, counts, KL, gradient

class VdaReference : public ScriptFixture {
 protected:
  static void SetUpTestSuite() { run_script("loss_ref_vda", "vda_reference.py", &dir_, &rc_); }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override { ASSERT_EQ(rc_, 0) << read_bytes(dir_ / "reference.log"); }
  static fs::path dir_;
  static int rc_;
};
fs::path VdaReference::dir_;
int VdaReference::rc_ = -1;

TEST_F(VdaReference, BoundsCountsKlAndGradientMatchALoopOverPointsAndCells) {
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "cases.rcvc").string());
  int cases = 0, paper_cases = 0;
  for (;; ++cases) {
    const Case c{&ref, "case" + std::to_string(cases) + "."};
    if (!c.has("points_t")) break;
    const std::string p = c.prefix;
    VoxelGridConfig cfg;
    const torch::Tensor dims = c("dims");
    cfg.nx = dims[0].item<int64_t>();
    cfg.ny = dims[1].item<int64_t>();
    cfg.nz = dims[2].item<int64_t>();
    cfg.adaptive = c("adaptive").item<int64_t>() != 0;
    cfg.smoothing = c("smoothing").item<double>();
    cfg.low_quantile = c("low_quantile").item<double>();
    cfg.high_quantile = c("high_quantile").item<double>();
    cfg.margin = c("margin").item<double>();
    for (int a = 0; a < 3; ++a) {
      cfg.metric_min[a] = c("metric_min")[a].item<double>();
      cfg.metric_max[a] = c("metric_max")[a].item<double>();
    }
    torch::Tensor pt = c("points_t").clone().requires_grad_();
    torch::Tensor ps = c("points_s").clone().requires_grad_();

    const VoxelBounds b = voxel_bounds(pt, cfg);
    const torch::Tensor box = c("hi") - c("lo");
    const double d_lo = ((b.lo - c("lo")).abs() / box).max().item<double>();
    const double d_hi = ((b.hi - c("hi")).abs() / box).max().item<double>();
    const torch::Tensor ct = voxel_counts(voxel_coordinates(pt, b, cfg), cfg);
    const torch::Tensor cs = voxel_counts(voxel_coordinates(ps, b, cfg), cfg);
    const double d_counts = std::max(max_abs(ct, c("counts_t")), max_abs(cs, c("counts_s")));
    // The KL is a sum of terms of both signs larger than itself: float32 leaves ~1e-8
    // absolute beside ~1e-5 relative (measured <= 7e-6 on 38 400 cells).
    const double ref_loss = c("loss").item<double>();
    const double kl_bound = 2e-5 * ref_loss + 2e-8;
    const double d_kl_counts = max_abs(kl_from_counts(c("counts_t"), c("counts_s"), cfg.smoothing),
                                       c("kl"));
    const torch::Tensor loss = vda_loss(pt, ps, cfg);
    const double d_loss = std::abs(loss.item<double>() - ref_loss);
    loss.backward();
    const double d_gt = max_rel(pt.grad(), c("grad_t")), d_gs = max_rel(ps.grad(), c("grad_s"));
    std::cout << p << " grid " << cfg.nx << "x" << cfg.ny << "x" << cfg.nz << ", "
              << pt.size(2) << " points: bounds |diff| / box size lo " << d_lo << " hi " << d_hi
              << "; counts max |diff| " << d_counts << "; KL from the reference counts |diff| "
              << d_kl_counts << "; loss " << loss.item<double>() << " |diff| " << d_loss << " (rel "
              << d_loss / ref_loss << ", bound " << kl_bound
              << "); gradient max |diff| / max |grad| t " << d_gt << " s " << d_gs << std::endl;
    EXPECT_LE(d_lo, 1e-6) << p;
    EXPECT_LE(d_hi, 1e-6) << p;
    EXPECT_EQ(d_counts, 0.0) << p;
    EXPECT_LE(d_kl_counts, kl_bound) << p;
    EXPECT_LE(d_loss, kl_bound) << p;
    EXPECT_LE(d_gt, 2e-5) << p;
    EXPECT_LE(d_gs, 2e-5) << p;
    // Not trivial: the clouds differ and both get a gradient.
    EXPECT_GT(c("loss").item<double>(), 1e-4) << p;
    EXPECT_GT(c("grad_t").abs().max().item<double>(), 0.0) << p;
    EXPECT_GT(c("grad_s").abs().max().item<double>(), 0.0) << p;
    // The literal n - ||sign(|V - j|)||_1 version where its [n, cells] table is small.
    if (pt.size(2) * cfg.cells() <= 200000) {
      torch::Tensor pt2 = c("points_t").clone().requires_grad_();
      torch::Tensor ps2 = c("points_s").clone().requires_grad_();
      const torch::Tensor l2 = vda_loss_reference(pt2, ps2, cfg);
      l2.backward();
      EXPECT_LE(std::abs(l2.item<double>() - ref_loss), kl_bound) << p;
      EXPECT_LE(max_rel(pt2.grad(), c("grad_t")), 2e-5) << p;
      EXPECT_LE(max_rel(ps2.grad(), c("grad_s")), 2e-5) << p;
    }
    // With (almost) no smoothing and every cell populated: the paper's bare KL of C / n.
    const torch::Tensor paper = c("paper_kl");
    if (!torch::isnan(paper).any().item<bool>()) {
      ++paper_cases;
      EXPECT_LE(std::abs(loss.item<double>() - paper.mean().item<double>()), kl_bound) << p;
    }
  }
  EXPECT_GE(cases, 5);
  EXPECT_GE(paper_cases, 1);
}

// The adaptive box by value, on clouds whose quantiles are known by hand.
TEST(VdaBounds, AdaptiveBoxIsTheQuantilesGrownByTheMarginAndMetricBoxIsFixed) {
  // 101 points per axis at 0, 1, ..., 100 (x), 2i - 50 (y), 0.5 i + 3 (z): the 1 % / 99 %
  // quantiles are the 2nd and 100th points; the box grows by 5 % of its size per side.
  const torch::Tensor i = torch::arange(101, torch::kFloat);
  const torch::Tensor p = torch::stack({i, 2 * i - 50, 0.5 * i + 3}).unsqueeze(0);  // [1, 3, 101]
  VoxelGridConfig cfg;
  VoxelBounds b = voxel_bounds(p, cfg);
  const double lo[3] = {1 - 0.05 * 98, -48 - 0.05 * 196, 3.5 - 0.05 * 49};
  const double hi[3] = {99 + 0.05 * 98, 148 + 0.05 * 196, 52.5 + 0.05 * 49};
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(b.lo[0][a].item<double>(), lo[a], 1e-4) << "axis " << a;
    EXPECT_NEAR(b.hi[0][a].item<double>(), hi[a], 1e-4) << "axis " << a;
  }
  // Other quantiles: 10 % / 80 % are the 11th and 81st points, margin 0.
  cfg.low_quantile = 0.1;
  cfg.high_quantile = 0.8;
  cfg.margin = 0;
  b = voxel_bounds(p, cfg);
  EXPECT_NEAR(b.lo[0][0].item<double>(), 10, 1e-4);
  EXPECT_NEAR(b.hi[0][0].item<double>(), 80, 1e-4);
  EXPECT_NEAR(b.lo[0][1].item<double>(), -30, 1e-4);
  EXPECT_NEAR(b.hi[0][2].item<double>(), 43, 1e-4);
  // Between points the quantile interpolates: 2.5 % of 100 intervals is 2.5.
  cfg.low_quantile = 0.025;
  b = voxel_bounds(p, cfg);
  EXPECT_NEAR(b.lo[0][0].item<double>(), 2.5, 1e-4);

  // A collapsed cloud, all points at (1, 2, 3): the box size is 1e-3 * mean(|lo| + |hi|) +
  // 1e-6 = 1e-3 * 4 + 1e-6 on every axis, grown by 5 % of that.
  VoxelGridConfig def;
  const torch::Tensor one = torch::tensor({1.f, 2.f, 3.f}).view({1, 3, 1}).repeat({1, 1, 50});
  b = voxel_bounds(one, def);
  const double size = 4e-3 + 1e-6;
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(b.lo[0][a].item<double>(), a + 1 - 0.05 * size, 1e-6) << "axis " << a;
    EXPECT_NEAR(b.hi[0][a].item<double>(), a + 1 + 0.05 * size, 1e-6) << "axis " << a;
  }
  // Each batch element has its own box.
  b = voxel_bounds(torch::cat({p, 2 * p}), def);
  EXPECT_NEAR(b.hi[1][0].item<double>(), 2 * hi[0], 2e-4);
  EXPECT_NEAR(b.lo[1][1].item<double>(), 2 * lo[1], 2e-4);

  // Metric: the configured box whatever the cloud.
  def.adaptive = false;
  b = voxel_bounds(p, def);
  for (int a = 0; a < 3; ++a) {
    EXPECT_EQ(b.lo[0][a].item<double>(), def.metric_min[a]);
    EXPECT_EQ(b.hi[0][a].item<double>(), def.metric_max[a]);
  }
}
