// The total objective on a synthetic snippet: the weighted sum of its terms, the
// ablation switches, gradients into all three networks, and poses from outside.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <atomic>
#include <cmath>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/objective.h"
#include "support/loss_terms_support.h"

using namespace rcvc_depth::core;

namespace {

torch::Tensor to_tensor(const cv::Mat& rgb) {
  cv::Mat f;
  rgb.convertTo(f, CV_32FC3, 1.0 / 255.0);
  return torch::from_blob(f.data, {1, f.rows, f.cols, 3}, torch::kFloat32)
      .permute({0, 3, 1, 2})
      .clone();
}

class Objective : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    configure_threads(0);
    synth::SequenceConfig cfg;
    cfg.width = 128;
    cfg.height = 64;
    cfg.frames = 3;
    seq_ = new synth::Sequence(cfg);
    synth::Renderer r(seq_->camera());
    synth::RenderedFrame f;
    for (int i = 0; i < 3; ++i) {
      seq_->render(i, &r, &f);
      batch_.images[i - 1] = to_tensor(f.rgb);
    }
    const auto& c = seq_->camera();
    batch_.K = intrinsics_matrix(c.fx, c.fy, c.cx, c.cy);
  }
  static void TearDownTestSuite() { delete seq_; }
  // True relative poses (target camera -> source camera) of the snippet.
  static std::map<int, torch::Tensor> true_poses() {
    std::map<int, torch::Tensor> poses;
    for (int f : {-1, 1}) {
      const Eigen::Matrix4d T =
          (seq_->camera_pose(f + 1).inverse() * seq_->camera_pose(1)).matrix();
      poses[f] = torch::from_blob(const_cast<double*>(T.data()), {1, 4, 4}, torch::kFloat64)
                     .transpose(1, 2)
                     .to(torch::kFloat32)
                     .clone();
    }
    return poses;
  }
  static synth::Sequence* seq_;
  static Batch batch_;
};
synth::Sequence* Objective::seq_ = nullptr;
Batch Objective::batch_;

ModelCard small_card() {
  ModelCard c;
  c.width = 128;
  c.height = 64;
  return c;
}

// Every parameter of the three networks, in one order.
std::vector<torch::Tensor> parameters_of(DepthModel& depth, PoseNet& pose, OffsetNet& offset) {
  std::vector<torch::Tensor> params;
  for (auto* m : std::vector<torch::nn::Module*>{depth.encoder().get(), depth.decoder().get(),
                                                 pose.get(), offset.get()}) {
    for (auto& p : m->parameters()) params.push_back(p);
  }
  return params;
}

// The objective and its gradients with a switch (core/nets/conv_kernels.h) set to `on` for the
// call, then back on.
std::pair<LossTerms, std::vector<torch::Tensor>> objective_with_gradients(
    DepthModel& depth, PoseNet& pose, OffsetNet& offset, const Batch& batch,
    const ObjectiveConfig& cfg, const std::vector<torch::Tensor>& params,
    std::atomic<bool>& on_switch, bool on) {
  on_switch = on;
  const LossTerms L = compute_objective(depth, pose, &offset, batch, cfg);
  const auto grads = torch::autograd::grad({L.total}, params, {}, false, false, true);
  on_switch = true;
  return {L, grads};
}

// |a - b| / |b| over all gradients that b has (a must have them too).
double relative_gradient_difference(const std::vector<torch::Tensor>& a,
                                    const std::vector<torch::Tensor>& b) {
  double diff = 0, norm = 0;
  for (size_t i = 0; i < b.size(); ++i) {
    if (!b[i].defined()) continue;
    EXPECT_TRUE(a[i].defined()) << "parameter " << i;
    if (!a[i].defined()) return INFINITY;
    diff += (a[i] - b[i]).pow(2).sum().item<double>();
    norm += b[i].pow(2).sum().item<double>();
  }
  return std::sqrt(diff / norm);
}

}  // namespace

TEST_F(Objective, TotalIsTheWeightedSumOfItsTerms) {
  torch::manual_seed(0);
  DepthModel depth(small_card());
  PoseNet pose(18);
  OffsetNet offset;
  const ObjectiveConfig cfg;
  const LossTerms L = compute_objective(depth, pose, &offset, batch_, cfg);
  for (const auto& t : {L.photometric, L.smoothness, L.re, L.df, L.vda}) {
    EXPECT_TRUE(std::isfinite(t.item<double>()));
    EXPECT_GT(t.item<double>(), 0.0);
  }
  EXPECT_NEAR(L.dfa.item<double>(), L.re.item<double>() + L.df.item<double>(), 1e-6);
  const double expected = L.photometric.item<double>() + 0.01 * L.smoothness.item<double>() +
                          0.05 * L.re.item<double>() + 0.005 * L.df.item<double>() +
                          0.005 * L.vda.item<double>();
  EXPECT_NEAR(L.total.item<double>(), expected, 1e-6);
  EXPECT_EQ(L.error_map.sizes(), (std::vector<int64_t>{1, 1, 64, 128}));
  EXPECT_EQ(L.pc.item<double>(), 0.0);

  // Gradients reach DepthNet, PoseNet and OffsetNet.
  L.total.backward();
  auto grad_norm = [](const torch::nn::Module& m) {
    double s = 0;
    for (const auto& p : m.parameters()) {
      if (p.grad().defined()) s += p.grad().abs().sum().item<double>();
    }
    return s;
  };
  EXPECT_GT(grad_norm(*depth.encoder()), 0.0);
  EXPECT_GT(grad_norm(*depth.decoder()), 0.0);
  EXPECT_GT(grad_norm(*pose), 0.0);
  EXPECT_GT(grad_norm(*offset), 0.0);
}

TEST_F(Objective, AblationSwitchesAndExternalPoses) {
  torch::manual_seed(1);
  DepthModel depth(small_card());
  PoseNet pose(18);
  ObjectiveConfig cfg;
  cfg.use_dfa = false;
  cfg.use_vda = false;
  cfg.use_pc = true;
  const std::map<int, torch::Tensor> poses = true_poses();
  const LossTerms L = compute_objective(depth, pose, nullptr, batch_, cfg, &poses);
  EXPECT_EQ(L.dfa.item<double>(), 0.0);
  EXPECT_EQ(L.vda.item<double>(), 0.0);
  EXPECT_GT(L.pc.item<double>(), 0.0);
  EXPECT_NEAR(L.total.item<double>(),
              L.photometric.item<double>() + 0.01 * L.smoothness.item<double>() +
                  0.005 * L.pc.item<double>(),
              1e-6);
  EXPECT_EQ((L.poses.at(1) - poses.at(1)).abs().max().item<double>(), 0.0);
  EXPECT_THROW(compute_objective(depth, pose, nullptr, batch_, ObjectiveConfig{}), c10::Error);

  // PoseNet's regression onto the known poses: per source frame, the mean over the 3x4
  // entries of |T_PoseNet - T_known|, the 9 rotation entries weighted, averaged over frames.
  for (double w : {1.0, 10.0}) {
    cfg.pose_supervision = 0.5;
    cfg.pose_rotation_weight = w;
    const LossTerms S = compute_objective(depth, pose, nullptr, batch_, cfg, &poses);
    double expected = 0;
    for (int f : {-1, 1}) {
      const torch::Tensor d = (S.posenet_poses.at(f) - poses.at(f)).abs().to(torch::kFloat64)[0];
      double sum = 0;
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 4; ++c) sum += (c < 3 ? w : 1.0) * d[r][c].item<double>();
      }
      expected += sum / 12.0 / 2.0;
    }
    EXPECT_NEAR(S.pose.item<double>(), expected, 1e-6) << "rotation weight " << w;
    EXPECT_NEAR(S.total.item<double>(), L.total.item<double>() + 0.5 * expected, 1e-5);
  }
}

TEST_F(Objective, WarmUpTrainsOffsetNetOnReconstructionOnly) {
  torch::manual_seed(2);
  DepthModel depth(small_card());
  PoseNet pose(18);
  OffsetNet offset;
  ObjectiveConfig cfg;
  cfg.use_df = false;  // the trainer's warm-up: L_RE only, no L_DF, no VDA
  cfg.use_vda = false;
  const LossTerms L = compute_objective(depth, pose, &offset, batch_, cfg);
  EXPECT_GT(L.re.item<double>(), 0.0);
  EXPECT_EQ(L.df.item<double>(), 0.0);
  EXPECT_NEAR(L.total.item<double>(),
              L.photometric.item<double>() + 0.01 * L.smoothness.item<double>() +
                  0.05 * L.re.item<double>(),
              1e-6);
  // The DFA part reaches OffsetNet and nothing else: the gradient of 0.05 L_RE alone.
  const torch::Tensor g_depth =
      torch::autograd::grad({L.dfa}, depth.decoder()->parameters(), {}, true, false, true)[0];
  EXPECT_FALSE(g_depth.defined() && g_depth.abs().max().item<double>() > 0);
  double offset_grad = 0;
  for (const auto& g :
       torch::autograd::grad({L.dfa}, offset->parameters(), {}, true, false, true)) {
    if (g.defined()) offset_grad += g.abs().sum().item<double>();
  }
  EXPECT_GT(offset_grad, 0.0);
}

// docs/losses.md / docs/training.md: "the pose held fixed under VDA" (and L_pc): PoseNet learns
// from L_ph only, so the two clouds cannot be made to agree by predicting no motion. With
// PoseNet's own poses warping the sources, L_VDA's and L_pc's gradients into PoseNet are
// zero while they reach DepthNet, and L_ph's reach PoseNet.
TEST_F(Objective, PoseIsHeldFixedUnderVdaAndPointCloudLoss) {
  torch::manual_seed(3);
  DepthModel depth(small_card());
  PoseNet pose(18);
  auto grad_sum = [](const torch::Tensor& loss, const std::vector<torch::Tensor>& params) {
    double s = 0;
    for (const auto& g : torch::autograd::grad({loss}, params, {}, true, false, true)) {
      if (g.defined()) s += g.abs().sum().item<double>();
    }
    return s;
  };
  for (const bool pc : {false, true}) {
    ObjectiveConfig cfg;
    cfg.use_dfa = false;
    cfg.use_vda = !pc;
    cfg.use_pc = pc;
    const LossTerms L = compute_objective(depth, pose, nullptr, batch_, cfg);
    const torch::Tensor term = pc ? L.pc : L.vda;
    ASSERT_GT(term.item<double>(), 0.0) << (pc ? "L_pc" : "L_VDA");
    EXPECT_EQ(grad_sum(term, pose->parameters()), 0.0) << (pc ? "L_pc" : "L_VDA");
    EXPECT_GT(grad_sum(term, depth.decoder()->parameters()), 0.0) << (pc ? "L_pc" : "L_VDA");
    EXPECT_GT(grad_sum(L.photometric, pose->parameters()), 0.0);
  }
}

// The training step's speed-ups change no loss (docs/speed.md, "Training step"):
// (1) the channels-last layouts of the training convolutions (core/nets/conv_kernels.h) give
// the same terms and gradients as plain NCHW up to rounding; (2) the identity
// reprojection, computed once per step, gives the photometric term that the per-scale
// computation (warp, then photometric_loss with the unwarped sources, at each scale, as
// Monodepth2 does) gives here in the test.
TEST_F(Objective, TrainingLayoutsAndTheSharedIdentityKeepTheLosses) {
  torch::manual_seed(0);
  DepthModel depth(small_card());
  PoseNet pose(18);
  OffsetNet offset;
  depth.train(true);
  pose->train(false);  // batch of one: batch-norm statistics of one sample in both runs
  offset->train(true);
  const ObjectiveConfig cfg;
  const std::vector<torch::Tensor> params = parameters_of(depth, pose, offset);
  auto run = [&](bool layouts) {
    return objective_with_gradients(depth, pose, offset, batch_, cfg, params,
                                    switches().training_layouts, layouts);
  };
  const auto [fast, g_fast] = run(true);
  const auto [plain, g_plain] = run(false);
  double worst_term = 0;
  for (auto t : {&LossTerms::total, &LossTerms::photometric, &LossTerms::smoothness, &LossTerms::re,
                 &LossTerms::df, &LossTerms::vda}) {
    const double a = (fast.*t).item<double>(), b = (plain.*t).item<double>();
    worst_term = std::max(worst_term, std::abs(a - b) / std::max(std::abs(b), 1e-12));
  }
  const double grad_diff = relative_gradient_difference(g_fast, g_plain);
  std::printf("layouts vs NCHW: worst relative term difference %.3g, gradient %.3g\n", worst_term,
              grad_diff);
  EXPECT_LT(worst_term, 1e-4);
  EXPECT_LT(grad_diff, 1e-3);

  // The photometric term from scratch, scale by scale, with the poses the objective used.
  torch::NoGradGuard no_grad;
  const DepthDecoderOutput out = depth.forward(batch_.images.at(0));
  double ph = 0;
  for (int s : cfg.scales) {
    const torch::Tensor d = torch::nn::functional::interpolate(
        out.disp.at(s), torch::nn::functional::InterpolateFuncOptions()
                            .size(std::vector<int64_t>{64, 128})
                            .mode(torch::kBilinear)
                            .align_corners(false));
    const torch::Tensor dep = disp_to_depth(d, 0.1, 100).second;
    std::vector<torch::Tensor> warped, sources;
    for (int f : {-1, 1}) {
      warped.push_back(warp_to_target(batch_.images.at(f), dep, batch_.K, fast.poses.at(f)));
      sources.push_back(batch_.images.at(f));
    }
    ph += photometric_loss(batch_.images.at(0), warped, sources).loss.item<double>();
  }
  ph /= double(cfg.scales.size());
  std::printf("photometric: objective %.8f, per-scale reference %.8f\n",
              fast.photometric.item<double>(), ph);
  EXPECT_NEAR(fast.photometric.item<double>(), ph, 1e-6 * std::max(1.0, ph));
}

// A card with focal_reference (rcvc_train --focal-reference): the depth that warps the
// sources and builds the clouds is the network's times (fx / width) / focal_reference of
// each sample. Reference from scratch: the network's depth doubled by hand (a reference of
// half the camera's fx / width), warped with the known poses. At the camera's own fx / width
// the terms are exactly those of a card without it.
TEST_F(Objective, FocalReferenceScalesTheDepthOfEachSample) {
  // The same weights for every reference: the same seed before each.
  auto model = [](double reference) {
    torch::manual_seed(3);
    ModelCard c = small_card();
    c.focal_reference = reference;
    DepthModel m(c);
    m.eval();
    return m;
  };
  DepthModel plain = model(0);
  const double ratio = batch_.K[0][0][0].item<double>() / 128.0;
  const std::map<int, torch::Tensor> poses = true_poses();
  ObjectiveConfig cfg;
  cfg.use_dfa = false;
  cfg.use_vda = false;  // (VDA's grid follows the cloud's extent: a scale changes it little)
  cfg.use_pc = true;
  cfg.scales = {0};
  PoseNet pose(18);
  pose->eval();
  torch::NoGradGuard no_grad;
  auto with_reference = [&](double reference) {
    DepthModel m = model(reference);
    return compute_objective(m, pose, nullptr, batch_, cfg, &poses);
  };
  const LossTerms none = compute_objective(plain, pose, nullptr, batch_, cfg, &poses);
  const LossTerms same = with_reference(ratio);
  const LossTerms half = with_reference(ratio / 2);
  EXPECT_NEAR(same.photometric.item<double>(), none.photometric.item<double>(), 1e-7);
  EXPECT_NEAR(same.pc.item<double>(), none.pc.item<double>(), 1e-7);

  const torch::Tensor dep =
      2.0 * disp_to_depth(plain.forward(batch_.images.at(0)).disp.at(0), 0.1, 100).second;
  std::vector<torch::Tensor> warped, sources;
  for (int f : {-1, 1}) {
    warped.push_back(warp_to_target(batch_.images.at(f), dep, batch_.K, poses.at(f)));
    sources.push_back(batch_.images.at(f));
  }
  const double ph = photometric_loss(batch_.images.at(0), warped, sources).loss.item<double>();
  // L_pc of the doubled clouds, the source's moved into the target frame.
  const torch::Tensor inv_K = torch::inverse(batch_.K);
  const torch::Tensor P_t = backproject_depth(dep, inv_K);
  double pc = 0;
  for (int f : {-1, 1}) {
    const torch::Tensor dep_s =
        2.0 * disp_to_depth(plain.forward(batch_.images.at(f)).disp.at(0), 0.1, 100).second;
    pc += point_cloud_loss(
              P_t, torch::matmul(torch::inverse(poses.at(f)), backproject_depth(dep_s, inv_K)))
              .item<double>();
  }
  pc /= 2;
  std::printf(
      "photometric: no reference %.6f, reference = fx / width %.6f, half of it %.6f, "
      "doubled depth by hand %.6f\n",
      none.photometric.item<double>(), same.photometric.item<double>(),
      half.photometric.item<double>(), ph);
  EXPECT_NEAR(half.photometric.item<double>(), ph, 1e-6);
  std::printf("L_pc: no reference %.6f, half of it %.6f, doubled depth by hand %.6f\n",
              none.pc.item<double>(), half.pc.item<double>(), pc);
  EXPECT_NEAR(half.pc.item<double>(), pc, 1e-5 * pc);
  EXPECT_GT(std::abs(half.photometric.item<double>() - none.photometric.item<double>()), 1e-4);
  EXPECT_GT(std::abs(half.pc.item<double>() - none.pc.item<double>()), 1e-3);
}

// The frames of a window share one forward of each network when no batch norm follows
// its batch (core/nets/conv_kernels.h, frames_independent): eval mode, the adaptation window's
// consistency, and frozen batch norm, its fine-tuning. The terms (and the gradients) are
// those of one forward per frame, and a window at batch 1 takes one DepthNet and one
// PoseNet forward instead of three and two. A network whose batch norm follows the batch
// (training) keeps one forward per frame: its terms are exactly those of the reference.
TEST_F(Objective, FramesOfAWindowShareForwardsAndKeepTheTerms) {
  torch::manual_seed(0);
  DepthModel depth(small_card());
  PoseNet pose(18);
  OffsetNet offset;
  const ObjectiveConfig cfg;
  const std::vector<torch::Tensor> params = parameters_of(depth, pose, offset);

  // The consistency: eval mode, no autograd (the inference path), convolutions counted.
  depth.eval();
  pose->eval();
  offset->eval();
  auto consistency = [&](bool shared) {
    const rcvc_test::OneConvKernel one_kernel;  // the sharing compared, not the kernels
    switches().shared_forwards = shared;
    torch::NoGradGuard no_grad;
    compute_objective(depth, pose, &offset, batch_, cfg);  // first sizes: packs, choices
    auto convolutions = [] { return PackedConv::all_runs() + one_channel_kernel_runs(); };
    const int64_t c0 = convolutions();
    LossTerms L = compute_objective(depth, pose, &offset, batch_, cfg);
    const int64_t convs = convolutions() - c0;
    switches().shared_forwards = true;
    return std::make_pair(L, convs);
  };
  const auto [shared, convs_shared] = consistency(true);
  const auto [own, convs_own] = consistency(false);
  const double eval_worst = rcvc_test::worst_term_difference(shared, own);
  std::printf(
      "eval: worst relative term difference %.3g; convolutions %ld "
      "shared, %ld one forward per frame\n",
      eval_worst, long(convs_shared), long(convs_own));
  EXPECT_LT(eval_worst, 1e-5);
  // DepthNet 34 convolutions a forward (test_nets; its 4 disparity heads by the one-channel
  // kernel), PoseNet's encoder 20 and decoder 4,
  // OffsetNet's extraction 4 and alignment 6 (its 1x1 of f_dc uncounted). Shared: one
  // forward of each, the reference's features extracted once. Own: three DepthNet
  // forwards, two PoseNet pairs, and per source both extractions and an alignment.
  EXPECT_EQ(convs_shared, 34 + 24 + (4 + 6));
  EXPECT_EQ(convs_own, 3 * 34 + 2 * 24 + 2 * (4 + 4 + 6));

  // Fine-tuning with frozen batch norm: the modules in eval mode, autograd on.
  auto fine_tune = [&](bool shared) {
    return objective_with_gradients(depth, pose, offset, batch_, cfg, params,
                                    switches().shared_forwards, shared);
  };
  const auto [ft_shared, g_shared] = fine_tune(true);
  const auto [ft_own, g_own] = fine_tune(false);
  const double ft_worst = rcvc_test::worst_term_difference(ft_shared, ft_own);
  const double ft_grad = relative_gradient_difference(g_shared, g_own);
  std::printf("frozen batch norm: worst relative term difference %.3g, gradient %.3g\n", ft_worst,
              ft_grad);
  EXPECT_LT(ft_worst, 1e-5);
  EXPECT_LT(ft_grad, 1e-4);

  // Batch norm in training mode: DepthNet and PoseNet keep their own forwards per frame
  // (sharing would mix the frames' statistics), so the terms equal the reference's.
  depth.train(true);
  pose->train(true);
  torch::manual_seed(1);
  const LossTerms tr_shared = compute_objective(depth, pose, &offset, batch_, cfg);
  switches().shared_forwards = false;
  const LossTerms tr_own = compute_objective(depth, pose, &offset, batch_, cfg);
  switches().shared_forwards = true;
  const double tr_depth = (tr_shared.disp - tr_own.disp).abs().max().item<double>();
  std::printf("batch norm training: disparity difference %.3g\n", tr_depth);
  EXPECT_EQ(tr_depth, 0.0);
  EXPECT_EQ((tr_shared.poses.at(1) - tr_own.poses.at(1)).abs().max().item<double>(), 0.0);
}
