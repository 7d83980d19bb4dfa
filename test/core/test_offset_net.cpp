// OffsetNet: shapes, zero initial offsets, a tiny training on two real KITTI frames
// that lowers L_RE, offsets that follow a known shift, and the inference path (oneDNN
// convolutions) against the module forward at every size.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/nets/offset_net.h"
#include "rcvc_depth/core/threads.h"
#include "support/tensor_support.h"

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
}

// The offsets align: trained on pairs of one real frame shifted against itself by a random
// horizontal shift (-12..12 px, so no fixed translation can be learnt by the convolutions),
// the offsets OffsetNet predicts for held-out pairs follow the shift: their mean x
// component rises with it (slope in feature pixels per image pixel; 1/4 if the offsets alone
// carried the shift at the features' 1/4 resolution, the kernel's taps and weights take the
// rest) and the y component hardly moves. Swapped x / y or unused offsets read ~0 slope.
TEST(OffsetNet, OffsetsFollowAKnownShift) {
  configure_threads(0);
  torch::manual_seed(0);
  const int kMargin = 16, kW = 256, kH = 80;
  const torch::Tensor wide = kitti_frame(0, kW + 2 * kMargin, 88).narrow(2, 0, kH);
  auto shifted = [&](int s) { return wide.narrow(3, kMargin + s, kW).contiguous(); };
  const torch::Tensor src = shifted(0);
  OffsetNet net;
  torch::optim::Adam opt(net->parameters(), torch::optim::AdamOptions(1e-3));
  for (int step = 0; step < 400; ++step) {
    const int s = 4 * static_cast<int>(torch::randint(-3, 4, {1}).item<int64_t>());
    opt.zero_grad();
    net->reconstruction_loss(shifted(s), src).backward();
    opt.step();
  }
  torch::NoGradGuard no_grad;
  const torch::Tensor f_src = net->extract(src);
  std::vector<double> shifts, dx, dy;
  for (int s : {-8, -4, 0, 4, 8}) {  // shifts of the training set; mean over every group and tap
    const AlignmentOutput o = net->align(f_src, net->extract(shifted(s)));
    // [B, G, 9 taps, (y, x), H/4, W/4]; columns 4..59: away from the borders the shift empties.
    const torch::Tensor off = o.offset.view({1, 8, 9, 2, kH / 4, kW / 4}).narrow(5, 4, kW / 4 - 8);
    shifts.push_back(s);
    dx.push_back(off.select(3, 1).mean().item<double>());
    dy.push_back(off.select(3, 0).mean().item<double>());
    std::printf("shift %+d px: mean offset x %.3f, y %.3f (feature px)\n", s, dx.back(), dy.back());
  }
  auto slope = [&](const std::vector<double>& v) {
    double mx = 0, my = 0, sxy = 0, sxx = 0;
    for (size_t i = 0; i < v.size(); ++i) mx += shifts[i] / v.size(), my += v[i] / v.size();
    for (size_t i = 0; i < v.size(); ++i)
      sxy += (shifts[i] - mx) * (v[i] - my), sxx += (shifts[i] - mx) * (shifts[i] - mx);
    return sxy / sxx;
  };
  const double kx = slope(dx), ky = slope(dy);
  std::printf("offset slope: x %.4f, y %.4f feature px per image px (x alone: 0.25)\n", kx, ky);
  for (size_t i = 1; i < dx.size(); ++i) EXPECT_GT(dx[i], dx[i - 1]) << "shift " << shifts[i];
  EXPECT_GT(kx, 0.08);  // measured 0.108
  EXPECT_LT(std::abs(ky), 0.3 * kx);
}

TEST(OffsetNet, NormalisedDepthFeatureLossPricesFlatFeaturesHighest) {
  torch::manual_seed(3);
  OffsetNet net;
  // f_dc as the identity (centre tap = identity matrix, no bias); offsets start at zero.
  {
    torch::NoGradGuard no_grad;
    auto p = net->named_parameters();
    p["dcn.weight"].zero_();
    for (int64_t c = 0; c < 64; ++c) p["dcn.weight"][c][c][1][1] = 1.0;
    p["dcn.bias"].zero_();
  }
  torch::Tensor a = torch::rand({1, 3, 64, 96}), b = torch::rand({1, 3, 64, 96});
  torch::Tensor fa = torch::randn({1, 64, 16, 24}), fb = torch::randn({1, 64, 16, 24});
  auto df = [&](const torch::Tensor& ref, const torch::Tensor& src, bool normalise = true) {
    return net->dfa_loss(a, b, ref, src, normalise).df.item<double>();
  };
  // Aligned features: 0. Uncorrelated ones: E(x - y)^2 / ((var x + var y) / 2) = 2.
  EXPECT_LT(df(fa, fa), 1e-10);
  EXPECT_NEAR(df(fa, fb), 2.0, 0.1);
  // Blind to the features' scale (up to the 1e-4 guard) ...
  EXPECT_NEAR(df(10 * fa, 10 * fb), df(fa, fb), 1e-3 * df(fa, fb));
  EXPECT_NEAR(df(0.1 * fa, 0.1 * fb), df(fa, fb), 1e-2 * df(fa, fb));
  // ... while the paper's plain squared error falls with the square of the scale.
  EXPECT_NEAR(df(0.1 * fa, 0.1 * fb, false), 0.01 * df(fa, fb, false), 1e-4 * df(fa, fb, false));
  // Flat features (no spatial structure, per-channel constants) are the cheap way down
  // for the plain loss and the most expensive one for the normalised loss.
  const torch::Tensor flat_a = 0.5 + 0.01 * fa, flat_b = 0.6 + 0.01 * fb;
  std::printf("L_DF plain: structured %.4f, flat %.4f; normalised: structured %.3f, flat %.1f\n",
              df(fa, fb, false), df(flat_a, flat_b, false), df(fa, fb), df(flat_a, flat_b));
  EXPECT_LT(df(flat_a, flat_b, false), 0.01 * df(fa, fb, false));
  EXPECT_GT(df(flat_a, flat_b), 10 * df(fa, fb));
}

// Issue 15: in eval mode without autograd OffsetNet runs every convolution through
// oneDNN (inference_conv2d; LibTorch's own choice at batch 1 is im2col + BLAS on small
// maps). Its outputs against the module forward of a copy with oneDNN inference off, at
// 320x96, 640x192, 1024x320 and an odd 352x224, with non-zero offsets.
TEST(OffsetNet, InferencePathKeepsTheOutputsAtEverySize) {
  configure_threads(0);
  torch::manual_seed(17);
  OffsetNet net, ref;
  {
    torch::NoGradGuard no_grad;
    auto p = net->named_parameters();
    p["offset_out.weight"].normal_(0.0, 0.02);  // offsets of about a pixel
    p["offset_out.bias"].normal_(0.0, 0.5);
    const auto from = net->named_parameters();
    for (auto& kv : ref->named_parameters()) kv.value().copy_(from[kv.key()]);
  }
  net->eval();
  ref->eval();
  torch::NoGradGuard no_grad;
  ASSERT_TRUE(net->takes_inference_path());
  const auto diff = rcvc_test::max_abs;
  for (auto [w, h] :
       std::vector<std::pair<int, int>>{{320, 96}, {640, 192}, {1024, 320}, {352, 224}}) {
    const torch::Tensor img_ref = kitti_frame(1, w, h), img_src = kitti_frame(0, w, h);
    const torch::Tensor fd_ref = torch::randn({1, 64, h / 4, w / 4});
    const torch::Tensor fd_src = torch::randn({1, 64, h / 4, w / 4});
    const torch::Tensor f = net->extract(img_src), f_ref = net->extract(img_ref);
    const AlignmentOutput a = net->align(f, f_ref);
    const torch::Tensor d = net->deform(fd_src, a.offset);
    const DfaTerms t = net->dfa_loss(img_ref, img_src, fd_ref, fd_src);

    switches().onednn_inference = false;
    EXPECT_FALSE(ref->takes_inference_path());
    const torch::Tensor g = ref->extract(img_src), g_ref = ref->extract(img_ref);
    const AlignmentOutput b = ref->align(g, g_ref);
    const torch::Tensor e = ref->deform(fd_src, b.offset);
    const DfaTerms u = ref->dfa_loss(img_ref, img_src, fd_ref, fd_src);
    switches().onednn_inference = true;

    const std::string at = std::to_string(w) + "x" + std::to_string(h);
    EXPECT_GT(b.offset.abs().mean().item<double>(), 0.1) << at << ": offsets near zero";
    EXPECT_LE(diff(f, g), 1e-5) << at;
    EXPECT_LE(diff(f_ref, g_ref), 1e-5) << at;
    EXPECT_LE(diff(a.offset, b.offset), 1e-5) << at;
    EXPECT_LE(diff(a.aligned, b.aligned), 1e-5) << at;
    EXPECT_LE(diff(a.reconstructed, b.reconstructed), 1e-5) << at;
    EXPECT_LE(diff(d, e), 1e-5) << at;
    EXPECT_LE(diff(t.re, u.re), 1e-5) << at;
    EXPECT_LE(diff(t.df, u.df), 1e-5) << at;
    std::printf(
        "%s: max |fast - module| offset %.1e, aligned %.1e, reconstructed %.1e, L_DF %.1e\n",
        at.c_str(), diff(a.offset, b.offset), diff(a.aligned, b.aligned),
        diff(a.reconstructed, b.reconstructed), diff(t.df, u.df));
  }
  // Train mode or autograd: the module forward.
  net->train();
  EXPECT_FALSE(net->takes_inference_path());
}
