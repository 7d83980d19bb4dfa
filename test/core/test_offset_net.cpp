// OffsetNet: shapes, zero initial offsets, and a tiny training on two real KITTI frames
// that lowers L_RE and learns non-zero offsets.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/nets/offset_net.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;

namespace {

// KITTI odometry 00 frame, gray replicated to RGB, resized to w x h: [1, 3, h, w].
torch::Tensor kitti_frame(int index, int w, int h) {
  char name[128];
  std::snprintf(name, sizeof(name), "%s/../shared/data/real/kitti_odometry_00/image_0/%06d.png",
                RCVC_SOURCE_DIR, index);
  cv::Mat gray = cv::imread(name, cv::IMREAD_GRAYSCALE);
  if (gray.empty()) throw std::runtime_error(std::string("cannot read ") + name);
  cv::Mat small, f;
  cv::resize(gray, small, cv::Size(w, h), 0, 0, cv::INTER_AREA);
  small.convertTo(f, CV_32F, 1.0 / 255.0);
  torch::Tensor t = torch::from_blob(f.data, {1, 1, h, w}, torch::kFloat32).clone();
  return t.repeat({1, 3, 1, 1});
}

}  // namespace

TEST(OffsetNet, ShapesAndZeroInitialOffsets) {
  OffsetNet net;
  torch::Tensor a = torch::rand({2, 3, 64, 96}), b = torch::rand({2, 3, 64, 96});
  torch::Tensor fa = net->extract(a);
  EXPECT_EQ(fa.sizes(), (std::vector<int64_t>{2, 64, 16, 24}));
  AlignmentOutput o = net->align(net->extract(b), fa);
  EXPECT_EQ(o.offset.sizes(), (std::vector<int64_t>{2, 8 * 2 * 9, 16, 24}));
  EXPECT_EQ(o.aligned.sizes(), (std::vector<int64_t>{2, 64, 16, 24}));
  EXPECT_EQ(o.reconstructed.sizes(), (std::vector<int64_t>{2, 3, 64, 96}));
  EXPECT_EQ(o.offset.abs().max().item<double>(), 0.0);
  // DFA reuses f_dc: the depth feature branch sees the same offsets and weights.
  torch::Tensor fd = torch::rand({2, 64, 16, 24});
  DfaTerms t = net->dfa_loss(a, b, fd, fd);
  EXPECT_NEAR(t.dfa.item<double>(), t.re.item<double>() + t.df.item<double>(), 1e-6);
  EXPECT_GT(t.df.item<double>(), 0.0);
}

TEST(OffsetNet, TrainingOnTwoRealFramesLowersReconstructionLoss) {
  configure_threads(0);
  torch::manual_seed(0);
  const torch::Tensor ref = kitti_frame(1, 256, 80), src = kitti_frame(0, 256, 80);
  OffsetNet net;
  torch::optim::Adam opt(net->parameters(), torch::optim::AdamOptions(1e-3));
  double first = 0, last = 0;
  for (int step = 0; step < 300; ++step) {
    opt.zero_grad();
    torch::Tensor l = net->reconstruction_loss(ref, src);
    l.backward();
    opt.step();
    if (step == 0) first = l.item<double>();
    last = l.item<double>();
  }
  torch::NoGradGuard no_grad;
  const AlignmentOutput o = net->align(net->extract(src), net->extract(ref));
  const double offset = o.offset.abs().mean().item<double>();
  std::printf("L_RE over 300 Adam steps: %.5f -> %.5f (x%.1f lower), mean |offset| %.3f px\n",
              first, last, first / last, offset);
  EXPECT_GT(first / last, 5.0);
  EXPECT_GT(offset, 1e-3);
}

TEST(OffsetNet, NormalisedDepthFeatureLossIgnoresTheFeaturesScale) {
  torch::manual_seed(3);
  OffsetNet net;
  torch::Tensor a = torch::rand({1, 3, 64, 96}), b = torch::rand({1, 3, 64, 96});
  torch::Tensor fa = torch::randn({1, 64, 16, 24}), fb = torch::randn({1, 64, 16, 24});
  auto df = [&](double s, bool normalise = true) {
    return net->dfa_loss(a, b, s * fa, s * fb, normalise).df.item<double>();
  };
  // With f_dc's bias, shrinking every depth feature drives the plain L_DF to |bias|^2 ...
  const double plain_small = df(1e-4, false);
  const torch::Tensor bias = net->named_parameters()["dcn.bias"];
  EXPECT_NEAR(plain_small, bias.pow(2).mean().item<double>(), 1e-3 * plain_small);
  EXPECT_LT(plain_small, 0.05 * df(1, false));
  // ... and the normalised one to (mean b^2) / (mean b^2 / 2) = 2: no way down there.
  EXPECT_NEAR(df(1e-4), 2.0, 1e-3);
  EXPECT_GT(df(1), 0.1);
  EXPECT_LE(df(1), 4.0);  // mean (x - y)^2 <= 2 (mean x^2 + mean y^2)
  // Without the bias, f_dc is linear and the normalised L_DF is exactly scale-free,
  // while the paper's plain squared error falls with the square of the scale.
  {
    torch::NoGradGuard no_grad;
    bias.zero_();
  }
  EXPECT_NEAR(df(10), df(1), 1e-5 * df(1));
  EXPECT_NEAR(df(0.01), df(1), 1e-3 * df(1));  // the 1e-8 guard of the denominator
  EXPECT_NEAR(df(0.1, false), 0.01 * df(1, false), 1e-5 * df(1, false));
}
