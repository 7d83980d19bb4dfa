// The total objective on a synthetic snippet: the weighted sum of its terms, the
// ablation switches, gradients into all three networks, and poses from outside.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "rcvc_depth/core/objective.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"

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
  // True relative poses (target camera -> source camera) from the synthetic drive.
  std::map<int, torch::Tensor> poses;
  for (int f : {-1, 1}) {
    const Eigen::Matrix4d T = (seq_->camera_pose(f + 1).inverse() * seq_->camera_pose(1)).matrix();
    poses[f] = torch::from_blob(const_cast<double*>(T.data()), {1, 4, 4}, torch::kFloat64)
                   .transpose(1, 2)
                   .to(torch::kFloat32)
                   .clone();
  }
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
  for (const auto& g : torch::autograd::grad({L.dfa}, offset->parameters(), {}, true, false, true)) {
    if (g.defined()) offset_grad += g.abs().sum().item<double>();
  }
  EXPECT_GT(offset_grad, 0.0);
}
