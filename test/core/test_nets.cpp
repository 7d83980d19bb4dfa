// Networks: output shapes, parameter count of the paper's R18 model, Monodepth2
// state-dict names, batch-norm folding, DepthModel on real images of any size.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/nets/pose_decoder.h"
#include "rcvc_depth/core/nets/pose_net.h"
#include "rcvc_depth/core/threads.h"
#include "support/tensor_support.h"

using namespace rcvc_depth::core;

namespace {

ModelCard card_with_layers(int layers) {
  ModelCard card;
  card.num_layers = layers;
  return card;
}

std::set<std::string> state_keys(const torch::nn::Module& m) {
  std::set<std::string> keys;
  for (const auto& p : m.named_parameters(true)) keys.insert(p.key());
  for (const auto& b : m.named_buffers(true)) keys.insert(b.key());
  return keys;
}

// Batch-norm statistics away from their defaults, so folding has work to do.
void randomise_batch_norm(torch::nn::Module& m, int seed) {
  torch::manual_seed(seed);
  torch::NoGradGuard no_grad;
  for (auto& kv : m.named_modules()) {
    if (auto* bn = kv.value()->as<torch::nn::BatchNorm2d>()) {
      bn->weight.uniform_(0.5, 1.5);
      bn->bias.normal_(0.0, 0.1);
      bn->running_mean.normal_(0.0, 0.1);
      bn->running_var.uniform_(0.5, 2.0);
    }
  }
}

// Copies every parameter and buffer of `from` into `to` (the same architecture).
void copy_weights(torch::nn::Module& to, const torch::nn::Module& from) {
  torch::NoGradGuard no_grad;
  const auto params = from.named_parameters(true);
  const auto buffers = from.named_buffers(true);
  for (auto& kv : to.named_parameters(true)) kv.value().copy_(params[kv.key()]);
  for (auto& kv : to.named_buffers(true)) kv.value().copy_(buffers[kv.key()]);
}

// `model` with randomised batch norm and `twin` with the same weights, both in eval mode
// with batch norm folded (two models whose inference paths keep their own state).
void fold_twins(DepthModel& model, DepthModel& twin, int seed) {
  randomise_batch_norm(*model.encoder(), seed);
  copy_weights(*twin.encoder(), *model.encoder());
  copy_weights(*twin.decoder(), *model.decoder());
  for (DepthModel* m : {&model, &twin}) {
    m->eval();
    m->fold_batch_norm();
  }
}


const std::vector<std::pair<int64_t, int64_t>>& parity_sizes() {  // W x H
  static const std::vector<std::pair<int64_t, int64_t>> sizes{
      {320, 96}, {640, 192}, {1024, 320}, {352, 224}};
  return sizes;
}

// The plain module forward of a second PoseNet with the same weights, never folded, with
// oneDNN inference off: the reference for PoseNet's inference path.
std::pair<torch::Tensor, torch::Tensor> reference_pose(PoseNet& ref, const torch::Tensor& pair) {
  switches().onednn_inference = false;
  EXPECT_FALSE(ref->takes_inference_path());
  auto out = ref->decoder->forward({ref->encoder->forward(pair).back()});
  switches().onednn_inference = true;
  EXPECT_FALSE(ref->encoder->folded());
  return out;
}

}  // namespace

class NetsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { configure_threads(0); }
};

TEST_F(NetsTest, EncoderAndDecoderShapesAt640x192And1024x320) {
  torch::NoGradGuard no_grad;
  ResnetEncoder enc(18, 1);
  DepthDecoder dec(enc->num_ch_enc());
  enc->eval();
  dec->eval();
  for (auto [w, h] : {std::pair<int64_t, int64_t>{640, 192}, {1024, 320}}) {
    auto feats = enc->forward(torch::rand({1, 3, h, w}));
    ASSERT_EQ(feats.size(), 5u);
    const int64_t ch[5] = {64, 64, 128, 256, 512};
    for (int i = 0; i < 5; ++i) {
      EXPECT_EQ(feats[i].sizes(), (std::vector<int64_t>{1, ch[i], h >> (i + 1), w >> (i + 1)}));
    }
    auto out = dec->forward(feats);
    for (int s = 0; s < 4; ++s) {
      EXPECT_EQ(out.disp[s].sizes(), (std::vector<int64_t>{1, 1, h >> s, w >> s}));
      EXPECT_GE(out.disp[s].min().item<float>(), 0.0f);
      EXPECT_LE(out.disp[s].max().item<float>(), 1.0f);
    }
    const int64_t dch[5] = {16, 32, 64, 128, 256};
    for (int i = 0; i < 5; ++i) {
      EXPECT_EQ(out.features[i].sizes(), (std::vector<int64_t>{1, dch[i], h >> i, w >> i}));
    }
  }
}

TEST_F(NetsTest, DeeperEncodersHaveMonodepth2Channels) {
  torch::NoGradGuard no_grad;
  ResnetEncoder r34(34, 1);
  ResnetEncoder r50(50, 1);
  EXPECT_EQ(r34->num_ch_enc(), (std::vector<int64_t>{64, 64, 128, 256, 512}));
  EXPECT_EQ(r50->num_ch_enc(), (std::vector<int64_t>{64, 256, 512, 1024, 2048}));
  r50->eval();
  auto feats = r50->forward(torch::rand({1, 3, 64, 96}));
  EXPECT_EQ(feats[4].sizes(), (std::vector<int64_t>{1, 2048, 2, 3}));
  DepthDecoder dec(r50->num_ch_enc());
  EXPECT_EQ(dec->forward(feats).disp[0].sizes(), (std::vector<int64_t>{1, 1, 64, 96}));
  EXPECT_THROW(ResnetEncoder(20, 1), std::invalid_argument);
}

TEST_F(NetsTest, R18DepthModelHas14Point3MillionParameters) {
  DepthModel model{ModelCard{}};
  // Paper, Table of model complexity: 14.3 M for the ResNet-18 DepthNet.
  EXPECT_NEAR(model.num_parameters() / 1e6, 14.3, 0.1);
}

TEST_F(NetsTest, StateDictNamesFollowMonodepth2) {
  ResnetEncoder enc(18, 1);
  const auto keys = state_keys(*enc);
  for (const char* k :
       {"encoder.conv1.weight", "encoder.bn1.running_var", "encoder.bn1.num_batches_tracked",
        "encoder.layer1.0.conv1.weight", "encoder.layer2.0.downsample.0.weight",
        "encoder.layer2.0.downsample.1.running_mean", "encoder.layer4.1.bn2.bias"}) {
    EXPECT_EQ(keys.count(k), 1u) << k;
  }
  EXPECT_EQ(keys.count("encoder.layer1.0.downsample.0.weight"), 0u);
  // 20 convs, 20 batch norms (5 tensors each), ResNet-18 without the classifier.
  EXPECT_EQ(keys.size(), 20u + 20u * 5u);

  DepthDecoder dec(enc->num_ch_enc());
  const auto dkeys = state_keys(*dec);
  EXPECT_EQ(dkeys.size(), 28u);                              // 14 convs with weight + bias
  EXPECT_EQ(dkeys.count("decoder.0.conv.conv.weight"), 1u);  // (upconv, 4, 0)
  EXPECT_EQ(dkeys.count("decoder.9.conv.conv.bias"), 1u);    // (upconv, 0, 1)
  EXPECT_EQ(dkeys.count("decoder.13.conv.weight"), 1u);      // (dispconv, 3)
  EXPECT_EQ(dec->named_parameters()["decoder.1.conv.conv.weight"].size(1), 256 + 256);

  ResnetEncoder pose_enc(18, 2);
  EXPECT_EQ(pose_enc->named_parameters()["encoder.conv1.weight"].size(1), 6);
  PoseDecoder pose(pose_enc->num_ch_enc(), 1, 2);
  EXPECT_EQ(state_keys(*pose),
            (std::set<std::string>{"net.0.weight", "net.0.bias", "net.1.weight", "net.1.bias",
                                   "net.2.weight", "net.2.bias", "net.3.weight", "net.3.bias"}));
}

TEST_F(NetsTest, PoseDecoderGivesScaledAxisAngleAndTranslation) {
  torch::NoGradGuard no_grad;
  ResnetEncoder enc(18, 2);
  PoseDecoder pose(enc->num_ch_enc(), 1, 2);
  enc->eval();
  auto feats = enc->forward(torch::rand({3, 6, 192, 640}));
  auto [aa, t] = pose->forward({feats.back()});
  EXPECT_EQ(aa.sizes(), (std::vector<int64_t>{3, 2, 1, 3}));
  EXPECT_EQ(t.sizes(), (std::vector<int64_t>{3, 2, 1, 3}));
  // The 0.01 factor keeps the initial motion small.
  EXPECT_LT(aa.abs().max().item<float>(), 0.05f);
}

TEST_F(NetsTest, FoldedBatchNormMatchesUnfoldedTo1e5) {
  torch::NoGradGuard no_grad;
  for (int layers : {18, 50}) {
    DepthModel model{card_with_layers(layers)};
    randomise_batch_norm(*model.encoder(), layers);
    model.eval();
    torch::manual_seed(7);
    torch::Tensor x = torch::rand({2, 3, 192, 640});
    switches().onednn_inference = false;  // (on, an unfolded model folds for inference itself)
    torch::Tensor plain = model.forward(x).disp[0];
    switches().onednn_inference = true;
    EXPECT_FALSE(model.encoder()->folded());
    model.fold_batch_norm();
    torch::Tensor folded = model.forward(x).disp[0];
    EXPECT_GT(plain.std().item<double>(), 1e-4) << "degenerate output, R" << layers;
    EXPECT_LE((plain - folded).abs().max().item<double>(), 1e-5) << "R" << layers;
    // Training drops the folded copy.
    model.train(true);
    model.eval();
    EXPECT_FALSE(model.encoder()->folded());
    switches().onednn_inference = false;
    EXPECT_EQ((model.forward(x).disp[0] - plain).abs().max().item<double>(), 0.0);
    switches().onednn_inference = true;
  }
}

// Issue 15: the inference path's convolutions on oneDNN directly (at batch 1 LibTorch's own
// choice sent layer4's and the decoder's small maps to im2col + BLAS), with weights prepacked
// once per input size (PackedConv). Same disparities and decoder features as one oneDNN call
// per convolution, as the plain conv2d path and as the unfolded module forward, at every size.
TEST_F(NetsTest, OneDnnInferenceConvolutionsKeepTheOutputAtEverySize) {
  torch::NoGradGuard no_grad;
  DepthModel model{card_with_layers(18)}, measured{card_with_layers(18)};
  fold_twins(model, measured, 18);
  for (auto [w, h] :
       std::vector<std::pair<int64_t, int64_t>>{{320, 96}, {640, 192}, {1024, 320}, {352, 224}}) {
    torch::manual_seed(11);
    const torch::Tensor x = torch::rand({1, 3, h, w});
    switches().onednn_inference = true;
    // Always prepacked: the 30 convolutions of ResNet-18 (the stem, 16 in the blocks, 3
    // downsamples) and the decoder's 10 run packed, the first forward of a size packing them,
    // the second reusing the packs; the 4 disparity heads take the one-channel kernel.
    switches().measured_kernel_choice = false;
    for (int rep = 0; rep < 2; ++rep) {
      const int64_t runs = PackedConv::runs(), unpacked = PackedConv::unpacked_runs();
      const int64_t heads = one_channel_kernel_runs();
      model.forward(x);
      EXPECT_EQ(PackedConv::runs() - runs, 30) << w << "x" << h << " forward " << rep;
      EXPECT_EQ(PackedConv::unpacked_runs(), unpacked) << w << "x" << h;
      EXPECT_EQ(one_channel_kernel_runs() - heads, 4) << w << "x" << h;
    }
    const DepthDecoderOutput fast = model.forward(x);
    // The heads through PackedConv too (before the one-channel kernel): all 34 packed.
    switches().one_channel_kernel = false;
    const int64_t runs_h = PackedConv::runs(), heads_h = one_channel_kernel_runs();
    const DepthDecoderOutput heads_packed = model.forward(x);
    EXPECT_EQ(PackedConv::runs() - runs_h, 34) << w << "x" << h;
    EXPECT_EQ(one_channel_kernel_runs(), heads_h) << "switches().one_channel_kernel off";
    switches().one_channel_kernel = true;
    // The default: each convolution's kernel chosen by timing at this size; all 30 go through
    // one of the three, with the same outputs.
    switches().measured_kernel_choice = true;
    const int64_t runs0 = PackedConv::runs(), unpacked0 = PackedConv::unpacked_runs();
    const int64_t all0 = PackedConv::all_runs(), wino0 = PackedConv::winograd_runs();
    const DepthDecoderOutput chosen = measured.forward(x);
    EXPECT_EQ(PackedConv::all_runs() - all0, 30) << w << "x" << h;
    std::printf("%ldx%ld: of 30 convolutions %ld chose the prepacked kernel, %ld one call, %ld "
                "Winograd\n",
                long(w), long(h), long(PackedConv::runs() - runs0),
                long(PackedConv::unpacked_runs() - unpacked0),
                long(PackedConv::winograd_runs() - wino0));
    // Forced: every 3x3 stride-1 convolution by oneDNN's Winograd kernel where this CPU has
    // one (the encoder's 13, the decoder's 10), the other 7 prepacked.
    const bool wino_here = PackedConv::winograd_available({64, 64, 3, 3}, {1, 64, h / 4, w / 4},
                                                          1, 1, true);
    switches().forced_conv_kernel = static_cast<int>(ConvKernel::kWinograd);
    const int64_t wino1 = PackedConv::winograd_runs(), packed1 = PackedConv::runs();
    const DepthDecoderOutput winograd = measured.forward(x);
    switches().forced_conv_kernel = -1;
    EXPECT_EQ(PackedConv::winograd_runs() - wino1, wino_here ? 23 : 0) << w << "x" << h;
    EXPECT_EQ(PackedConv::runs() - packed1, wino_here ? 7 : 30) << w << "x" << h;
    double wino_worst = 0;
    for (size_t s = 0; s < winograd.disp.size(); ++s) {
      if (winograd.disp[s].defined())
        wino_worst = std::max(wino_worst, rcvc_test::max_abs(winograd.disp[s], fast.disp[s]));
    }
    std::printf("%ldx%ld: Winograd wherever it applies (%s here): disparities against always "
                "prepacked %.2g\n",
                long(w), long(h), wino_here ? "offered" : "not offered", wino_worst);
    switches().prepacked_inference = false;  // one oneDNN call per convolution, packing each
    const int64_t runs = PackedConv::runs();
    const DepthDecoderOutput unpacked = model.forward(x);
    EXPECT_EQ(PackedConv::runs(), runs) << "switches().prepacked_inference off still packs";
    switches().prepacked_inference = true;
    switches().onednn_inference = false;
    const DepthDecoderOutput before = model.forward(x);
    switches().onednn_inference = true;
    model.set_fast_inference(false);
    const DepthDecoderOutput plain = model.forward(x);
    model.set_fast_inference(true);
    for (size_t s = 0; s < fast.disp.size(); ++s) {
      if (!fast.disp[s].defined()) continue;
      EXPECT_GT(fast.disp[s].std().item<double>(), 1e-4) << w << "x" << h << " degenerate";
      for (const auto* other : {&unpacked, &before, &plain, &chosen, &heads_packed, &winograd}) {
        EXPECT_LE((fast.disp[s] - other->disp[s]).abs().max().item<double>(), 1e-5)
            << w << "x" << h << " scale " << s;
      }
    }
    for (size_t i = 0; i < fast.features.size(); ++i) {  // the decoder features DFA aligns
      const double range = unpacked.features[i].abs().max().item<double>();
      for (const auto* other : {&unpacked, &winograd}) {
        EXPECT_LE((fast.features[i] - other->features[i]).abs().max().item<double>(),
                  1e-5 * std::max(1.0, range))
            << w << "x" << h << " feature " << i;
      }
    }
  }
}

// Issue 15: the disparity heads' one-channel kernel against the head module's own forward
// (reflection pad, then LibTorch's conv2d on NCHW input: the training path), for each head's
// channel count and two others, batch 2, widths that leave 0-3 pixels after the kernel's
// groups of four, and maps down to 2 x 2. Channels not a multiple of 8 (12) and a padded
// input in NCHW layout still give the same values (the first through PackedConv). The
// machines this runs on have AVX2 and FMA: the kernel's run count is asserted, not assumed.
TEST_F(NetsTest, OneChannelHeadsEqualTheModuleConvolution) {
  torch::NoGradGuard no_grad;
  double worst = 0;
  int cases = 0;
  for (int64_t c : {16, 32, 64, 128, 8, 24, 12}) {
    for (auto [h, w] : std::vector<std::pair<int64_t, int64_t>>{
             {96, 320}, {48, 161}, {5, 7}, {13, 10}, {2, 2}, {3, 1027}}) {
      torch::manual_seed(c * 1000 + w);
      Conv3x3 head(c, 1);
      head->eval();
      const torch::Tensor x = torch::randn({2, c, h, w});
      const torch::Tensor ref = head->forward(x);
      head->set_inference_weight(true);
      for (bool cl : {true, false}) {
        const torch::Tensor padded = torch::reflection_pad2d(x, {1, 1, 1, 1})
                                         .contiguous(cl ? torch::MemoryFormat::ChannelsLast
                                                        : torch::MemoryFormat::Contiguous);
        const int64_t runs0 = one_channel_kernel_runs();
        const torch::Tensor got = head->forward_padded(padded);
        EXPECT_EQ(one_channel_kernel_runs() - runs0, c % 8 == 0 ? 1 : 0) << c << " " << h << "x" << w;
        ASSERT_EQ(got.sizes(), ref.sizes());
        const double scale = std::max(1.0, ref.abs().max().item<double>());
        const double d = rcvc_test::max_abs(got, ref) / scale;
        EXPECT_LE(d, 1e-5) << c << " channels, " << h << "x" << w << (cl ? " channels-last" : " NCHW");
        worst = std::max(worst, d);
        ++cases;
      }
    }
  }
  std::printf("one-channel heads: %d cases, worst difference to the module forward %.2g of the "
              "output's range\n",
              cases, worst);
}

// One model inferred on by several threads at once (a published model read by two depth
// nodelets), each meeting sizes the model has not seen: the kernel choices and packs are made
// under one lock, and every thread gets the disparities of a single-threaded forward.
TEST_F(NetsTest, ThreadsSharingAModelMeetNewSizesAtOnce) {
  DepthModel model{card_with_layers(18)}, ref{card_with_layers(18)};
  fold_twins(model, ref, 4);
  const std::vector<std::pair<int64_t, int64_t>> sizes{{320, 96}, {384, 128}, {448, 160}};
  std::vector<torch::Tensor> inputs, expected;
  {
    c10::InferenceMode guard;
    for (auto [w, h] : sizes) {
      torch::manual_seed(w);
      inputs.push_back(torch::rand({1, 3, h, w}));
      expected.push_back(ref.forward(inputs.back()).disp[0]);
    }
  }
  auto convolutions = [] { return PackedConv::all_runs() + one_channel_kernel_runs(); };
  const int64_t runs0 = convolutions();
  std::vector<double> worst(4, 0.0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      c10::InferenceMode guard;
      for (size_t k = 0; k < sizes.size(); ++k) {
        const size_t i = (k + t) % sizes.size();  // the threads start on different sizes
        const torch::Tensor d = model.forward(inputs[i]).disp[0];
        worst[t] = std::max(worst[t], (d - expected[i]).abs().max().item<double>());
      }
    });
  }
  for (auto& th : threads) th.join();
  for (int t = 0; t < 4; ++t) EXPECT_LE(worst[t], 1e-5) << "thread " << t;
  EXPECT_EQ(convolutions() - runs0, 4 * 3 * 34);
}

// Issue 15: the kernel choices are the process's, per layer shape and input size. A second
// model of the same architecture (an adapted copy handed over, a checkpoint reloaded) meets
// a size the first already met without timing anything: it packs its own weights, takes
// the same kernel for every convolution, and gives its own disparities.
TEST_F(NetsTest, ASecondModelOfTheSameLayersTakesTheKernelChoicesMadeBefore) {
  switches().measured_kernel_choice = true;
  torch::manual_seed(21);
  DepthModel first{card_with_layers(18)};
  DepthModel second{card_with_layers(18)};  // other random weights
  for (DepthModel* m : {&first, &second}) {
    m->eval();
    m->fold_batch_norm();
  }
  c10::InferenceMode guard;
  const torch::Tensor x = torch::rand({1, 3, 96, 288});  // a size no other test here meets
  const int64_t timings0 = PackedConv::kernel_timings();
  const int64_t sizes0 = PackedConv::sizes_met_on_this_thread();
  first.forward(x);
  // 30 convolutions met the size (the 4 disparity heads take the one-channel kernel, which
  // neither packs nor times), 25 layer shapes timed: layer1's two blocks are the same two
  // convolutions (64 -> 64 with the ReLU fused, then without), and in layers 2-4 the second
  // block repeats the first block's second convolution (3 of them).
  EXPECT_EQ(PackedConv::sizes_met_on_this_thread() - sizes0, 30);
  EXPECT_EQ(PackedConv::kernel_timings() - timings0, 25);
  int64_t packed = PackedConv::runs(), unpacked = PackedConv::unpacked_runs();
  int64_t wino = PackedConv::winograd_runs();
  const torch::Tensor d_first = first.forward(x).disp[0];
  const int64_t first_packed = PackedConv::runs() - packed;
  const int64_t first_unpacked = PackedConv::unpacked_runs() - unpacked;
  const int64_t first_wino = PackedConv::winograd_runs() - wino;

  const int64_t timings1 = PackedConv::kernel_timings();
  const int64_t sizes1 = PackedConv::sizes_met_on_this_thread();
  packed = PackedConv::runs();
  unpacked = PackedConv::unpacked_runs();
  wino = PackedConv::winograd_runs();
  const torch::Tensor d_second = second.forward(x).disp[0];
  EXPECT_EQ(PackedConv::kernel_timings() - timings1, 0);
  EXPECT_EQ(PackedConv::sizes_met_on_this_thread() - sizes1, 30);  // its own packs
  EXPECT_EQ(PackedConv::runs() - packed, first_packed);
  EXPECT_EQ(PackedConv::unpacked_runs() - unpacked, first_unpacked);
  EXPECT_EQ(PackedConv::winograd_runs() - wino, first_wino);
  second.set_fast_inference(false);
  const torch::Tensor plain = second.forward(x).disp[0];
  EXPECT_LE(rcvc_test::max_abs(d_second, plain), 1e-5);
  EXPECT_GT(rcvc_test::max_abs(d_second, d_first), 1e-4);  // not the first model's packs
  std::printf("288x96: the first model timed 25 layer shapes (%ld prepacked, %ld one call, %ld "
              "Winograd), the second %ld; its disparity against its module forward %.2g\n",
              long(first_packed), long(first_unpacked), long(first_wino),
              long(PackedConv::kernel_timings() - timings1), rcvc_test::max_abs(d_second, plain));
}

// Issue 15: a DepthModel never folded (a Trainer's, evaluated by the adaptation window's
// consistency) takes the inference path in eval mode without autograd, folding itself and
// refolding after an optimiser step; with autograd it stays the module forward.
TEST_F(NetsTest, UnfoldedDepthModelFoldsForInferenceAndFollowsItsWeights) {
  DepthModel model{card_with_layers(18)}, ref{card_with_layers(18)};
  randomise_batch_norm(*model.encoder(), 3);
  model.eval();
  torch::manual_seed(5);
  const torch::Tensor x = torch::rand({1, 3, 96, 320});
  auto reference = [&] {
    copy_weights(*ref.encoder(), *model.encoder());
    copy_weights(*ref.decoder(), *model.decoder());
    ref.eval();
    torch::NoGradGuard no_grad;
    switches().onednn_inference = false;
    DepthDecoderOutput out = ref.forward(x);
    switches().onednn_inference = true;
    return out;
  };
  auto fast = [&] {
    torch::NoGradGuard no_grad;
    return model.forward(x);
  };
  // First folded under c10::InferenceMode (infer): the refolds below, under NoGradGuard,
  // cannot rewrite those inference tensors in place and take new ones.
  model.infer(x);
  EXPECT_TRUE(model.encoder()->folded());
  torch::Tensor previous;
  for (int round = 0; round < 3; ++round) {
    const DepthDecoderOutput want = reference(), got = fast();
    EXPECT_TRUE(model.encoder()->folded()) << "round " << round;
    // The step moved the output well past the tolerance (stale folded weights would fail).
    if (previous.defined()) {
      EXPECT_GT(rcvc_test::max_abs(previous, want.disp[0]), 1e-3) << round;
    }
    previous = want.disp[0];
    std::printf("round %d: max |feature| %.2e, max |fast - module| %.1e\n", round,
                want.features[2].abs().max().item<double>(),
                rcvc_test::max_abs(got.features[2], want.features[2]));
    EXPECT_GT(want.disp[0].std().item<double>(), 1e-4);
    for (int s = 0; s < 4; ++s) {
      EXPECT_LE(rcvc_test::max_abs(got.disp[s], want.disp[s]), 1e-5)
          << "round " << round << " scale " << s;
    }
    EXPECT_LE(rcvc_test::max_abs(got.features[2], want.features[2]), 1e-5) << "round " << round;
    // With autograd (a Trainer step in eval mode, frozen batch norm): the module forward,
    // gradients and all, not the folded copy.
    const torch::Tensor with_grad = model.forward(x).disp[0];
    ASSERT_TRUE(with_grad.requires_grad());
    EXPECT_LE(rcvc_test::max_abs(with_grad.detach(), want.disp[0]), 1e-5);
    if (round == 2) break;
    // An optimiser step changes the weights in place: the next inference refolds.
    torch::optim::Adam opt(model.encoder()->parameters(), torch::optim::AdamOptions(1e-4));
    opt.zero_grad();
    with_grad.mean().backward();
    ASSERT_TRUE(model.encoder()->named_parameters()["encoder.conv1.weight"].grad().defined());
    opt.step();
  }
}

// Issue 15: PoseNet's inference path (folded batch norm, oneDNN convolutions at every
// size) against the plain module forward of an unfolded copy with oneDNN off.
TEST_F(NetsTest, PoseNetInferencePathKeepsThePoseAtEverySize) {
  PoseNet pose(18), ref(18);
  randomise_batch_norm(*pose, 21);
  {
    // A decoder whose outputs are not ~0 (its init gives |pose| ~ 1e-3 after the 0.01).
    torch::NoGradGuard no_grad;
    for (auto& kv : pose->decoder->named_parameters()) kv.value().mul_(4.0);
  }
  copy_weights(*ref, *pose);
  pose->eval();
  ref->eval();
  torch::NoGradGuard no_grad;
  EXPECT_TRUE(pose->takes_inference_path());
  for (auto [w, h] : parity_sizes()) {
    torch::manual_seed(w + h);
    const torch::Tensor target = torch::rand({1, 3, h, w}), source = torch::rand({1, 3, h, w});
    const torch::Tensor pair = torch::cat({target, source}, 1);
    const auto [aa, t] = pose->predict(pair);
    EXPECT_TRUE(pose->encoder->folded()) << w << "x" << h;
    const auto [aa_ref, t_ref] = reference_pose(ref, pair);
    const double scale =
        std::max(aa_ref.abs().max().item<double>(), t_ref.abs().max().item<double>());
    EXPECT_GT(scale, 1e-3) << w << "x" << h << " degenerate pose";
    EXPECT_LE(rcvc_test::max_abs(aa, aa_ref), 1e-5) << w << "x" << h;
    EXPECT_LE(rcvc_test::max_abs(t, t_ref), 1e-5) << w << "x" << h;
    // Relative too (the pose is small: 1e-5 absolute alone would pass a 1 % error).
    EXPECT_LE(rcvc_test::max_abs(aa, aa_ref), 1e-4 * scale) << w << "x" << h;
    EXPECT_LE(rcvc_test::max_abs(t, t_ref), 1e-4 * scale) << w << "x" << h;
    std::printf("%ldx%ld: max |fast - module| axisangle %.1e, translation %.1e (max |pose| %.1e)\n",
                long(w), long(h), rcvc_test::max_abs(aa, aa_ref), rcvc_test::max_abs(t, t_ref), scale);
    // transform (the objective's call), both frame orders.
    for (int f : {-1, 1}) {
      switches().onednn_inference = false;
      const torch::Tensor T_ref = ref->transform(target, source, f);
      switches().onednn_inference = true;
      EXPECT_LE(rcvc_test::max_abs(pose->transform(target, source, f), T_ref), 1e-5) << w << "x" << h;
    }
  }
}

// The pose inference path follows in-place weight changes (an adaptation step), and with
// autograd or in train mode PoseNet runs its module forward.
TEST_F(NetsTest, PoseNetInferencePathFollowsItsWeightsAndLeavesTraining) {
  PoseNet pose(18), ref(18);
  randomise_batch_norm(*pose, 4);
  pose->eval();
  ref->eval();
  torch::manual_seed(9);
  const torch::Tensor pair = torch::rand({2, 6, 96, 320});  // batch 2 too
  torch::Tensor previous;
  for (int round = 0; round < 3; ++round) {
    copy_weights(*ref, *pose);
    std::pair<torch::Tensor, torch::Tensor> got, want;
    {
      torch::NoGradGuard no_grad;
      got = pose->predict(pair);
      want = reference_pose(ref, pair);
    }
    // Absolute and relative (the pose is small); a step moves it well past that, so
    // stale folded weights would fail.
    const double tol = std::min(1e-5, 1e-4 * std::max(want.first.abs().max().item<double>(),
                                                      want.second.abs().max().item<double>()));
    EXPECT_LE(rcvc_test::max_abs(got.first, want.first), tol) << "round " << round;
    EXPECT_LE(rcvc_test::max_abs(got.second, want.second), tol) << "round " << round;
    if (previous.defined()) {
      EXPECT_GT(rcvc_test::max_abs(previous, want.second), 10 * tol) << round;
    }
    previous = want.second;
    EXPECT_FALSE(pose->takes_inference_path());  // grad mode on
    const auto trained = pose->predict(pair);
    ASSERT_TRUE(trained.second.requires_grad());
    EXPECT_LE(rcvc_test::max_abs(trained.second.detach(), want.second), tol);
    if (round == 2) break;
    torch::optim::Adam opt(pose->parameters(), torch::optim::AdamOptions(1e-4));
    opt.zero_grad();
    (trained.first.sum() + trained.second.sum()).backward();
    opt.step();
  }
  pose->train();
  torch::NoGradGuard no_grad;
  EXPECT_FALSE(pose->takes_inference_path());
}

TEST_F(NetsTest, DepthModelTakesAnyImageSize) {
  DepthModel model{ModelCard{}};
  model.eval();
  model.fold_batch_norm();
  const std::string path =
      std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/monodepth2_sample/test_image.jpg";
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty()) << path;
  ASSERT_EQ(image.cols, 638);
  auto out = model.infer(image, ColorOrder::kBGR);
  EXPECT_EQ(out.disp.sizes(), (std::vector<int64_t>{1, 1, 192, 640}));
  auto full = model.infer(image, ColorOrder::kBGR, true);
  EXPECT_EQ(full.depth.sizes(), (std::vector<int64_t>{1, 1, 235, 638}));
  EXPECT_GE(full.depth.min().item<double>(), 0.1 - 1e-5);
  EXPECT_LE(full.depth.max().item<double>(), 100.0 + 1e-3);
  // Grayscale (KITTI odometry) and float inputs go through the same path.
  cv::Mat gray = cv::imread(
      std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_odometry_00/image_0/000000.png",
      cv::IMREAD_UNCHANGED);
  ASSERT_EQ(gray.channels(), 1);
  EXPECT_EQ(model.infer(gray, ColorOrder::kRGB).depth.size(3), 640);
  // RGB order: the BGR image converted by hand gives the same network input.
  cv::Mat rgb;
  cv::cvtColor(image, rgb, cv::COLOR_BGR2RGB);
  EXPECT_EQ((model.preprocess(rgb, ColorOrder::kRGB) - model.preprocess(image, ColorOrder::kBGR))
                .abs()
                .max()
                .item<float>(),
            0.0f);
  EXPECT_THROW(model.infer(cv::Mat(), ColorOrder::kRGB), std::invalid_argument);
  EXPECT_THROW(model.infer(cv::Mat(4, 4, CV_8UC2), ColorOrder::kRGB), std::invalid_argument);
}

TEST_F(NetsTest, ThreadsDefaultToHardwareConcurrency) {
  EXPECT_EQ(configure_threads(0), hardware_threads());
  EXPECT_EQ(configure_threads(1), 1);
  EXPECT_EQ(configure_threads(0), hardware_threads());
}
