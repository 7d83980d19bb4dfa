// Deformable convolution v1: parity with torchvision.ops.deform_conv2d (forward and the
// gradients for input, offset, weight, bias; cases from test/python/deform_conv_reference.py),
// reduction to conv2d for zero and whole-pixel offsets, finite differences, shape errors, the
// module, and the memory and time of a DFA-sized call.
#include <c10/core/CPUAllocator.h>
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <sstream>
#include <string>
#include <unordered_map>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/nets/deform_conv.h"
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

// The c10::Error message of `f`, or "" when it does not throw one.
template <typename Fn>
std::string error_of(Fn f) {
  try {
    f();
  } catch (const c10::Error& e) {
    return e.what();
  }
  return "";
}

// Offsets of G groups, all taps moved by (dy, dx): [B, 2*G*k*k, Ho, Wo].
torch::Tensor constant_offset(int64_t B, int64_t G, int64_t k, int64_t Ho, int64_t Wo, double dy,
                              double dx) {
  torch::Tensor off = torch::empty({B, G * k * k, 2, Ho, Wo});
  off.select(2, 0).fill_(dy);
  off.select(2, 1).fill_(dx);
  return off.view({B, 2 * G * k * k, Ho, Wo});
}

// A smooth image with detail in both directions (so every sample point has a gradient).
torch::Tensor texture(int64_t B, int64_t C, int64_t H, int64_t W) {
  torch::Tensor y = torch::arange(H, torch::kFloat).view({1, 1, H, 1});
  torch::Tensor x = torch::arange(W, torch::kFloat).view({1, 1, 1, W});
  torch::Tensor c = torch::arange(B * C, torch::kFloat).view({B, C, 1, 1});
  return torch::sin(0.7 * x + 0.3 * c) * torch::cos(0.5 * y - 0.2 * c) + 0.1 * y;
}

// Wraps LibTorch's CPU allocator and records the peak of the bytes it handed out that are
// still alive, so a test can bound what one call allocates. oneDNN allocates through
// raw_allocate, so the data pointer is its own context and sizes live in a table.
class PeakCpuAllocator final : public c10::Allocator {
 public:
  explicit PeakCpuAllocator(c10::Allocator* inner) : inner_(inner) { instance_ = this; }

  c10::DataPtr allocate(size_t n) const override {
    void* ptr = inner_->raw_allocate(n);
    std::lock_guard<std::mutex> lock(mutex_);
    sizes_[ptr] = static_cast<int64_t>(n);
    live_ += static_cast<int64_t>(n);
    peak_ = std::max(peak_, live_);
    return {ptr, ptr, &release, c10::Device(c10::DeviceType::CPU)};
  }
  c10::DeleterFnPtr raw_deleter() const override { return &release; }

  // Peak live bytes since the last reset, above what was live at the reset.
  int64_t peak() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return peak_ - base_;
  }
  void reset() {
    std::lock_guard<std::mutex> lock(mutex_);
    base_ = peak_ = live_;
  }

 private:
  static void release(void* ptr) {
    PeakCpuAllocator* self = instance_;
    {
      std::lock_guard<std::mutex> lock(self->mutex_);
      auto it = self->sizes_.find(ptr);
      if (it != self->sizes_.end()) {
        self->live_ -= it->second;
        self->sizes_.erase(it);
      }
    }
    self->inner_->raw_deallocate(ptr);
  }
  static PeakCpuAllocator* instance_;
  c10::Allocator* inner_;
  mutable std::mutex mutex_;
  mutable std::unordered_map<void*, int64_t> sizes_;
  mutable int64_t live_ = 0, peak_ = 0;
  int64_t base_ = 0;
};
PeakCpuAllocator* PeakCpuAllocator::instance_ = nullptr;

}  // namespace

// --------------------------------------------------------------------------
// Parity with torchvision

class DeformConvReference : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fresh_dir("deform_conv");
    rc_ = run(std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                  "/test/python/deform_conv_reference.py --out " + dir_.string() + " --seed 0",
              dir_ / "reference.log");
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override { ASSERT_EQ(rc_, 0) << read_bytes(dir_ / "reference.log"); }
  static fs::path dir_;
  static int rc_;
};
fs::path DeformConvReference::dir_;
int DeformConvReference::rc_ = -1;

TEST_F(DeformConvReference, MatchesTorchvisionForwardAndGradients) {
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "cases.rcvc").string());
  EXPECT_NE(ref.card_text.find("format: rcvc-reference"), std::string::npos) << ref.card_text;
  int cases = 0;
  double all_abs = 0, all_rel = 0;
  for (;; ++cases) {
    const std::string p = "case" + std::to_string(cases) + ".";
    if (!ref.find(p + "input")) break;
    auto get = [&](const std::string& name) {
      const torch::Tensor* t = ref.find(p + name);
      if (!t) ADD_FAILURE() << "reference lacks " << p << name;
      return t ? *t : torch::Tensor();
    };
    auto ival = [&](const std::string& name) { return get(name).item<int64_t>(); };
    torch::Tensor input = get("input").clone().requires_grad_();
    torch::Tensor offset = get("offset").clone().requires_grad_();
    torch::Tensor weight = get("weight").clone().requires_grad_();
    torch::Tensor bias;
    if (ival("has_bias")) bias = get("bias").clone().requires_grad_();

    torch::Tensor out = deform_conv2d(input, offset, weight, bias, ival("stride"), ival("padding"),
                                      ival("dilation"));
    ASSERT_EQ(out.sizes(), get("output").sizes()) << p;
    (out * get("grad_output")).sum().backward();

    // Per tensor max |ours - torchvision| and the same over max |torchvision|.
    double worst_abs = 0, worst_rel = 0;
    std::string line;
    auto compare = [&](const std::string& what, const torch::Tensor& ours,
                       const std::string& name) {
      const torch::Tensor theirs = get(name);
      const double d = max_abs(ours, theirs);
      const double rel = d / std::max(theirs.abs().max().item<double>(), 1e-30);
      std::ostringstream o;
      o << ", " << what << " " << d << " (rel " << rel << ")";
      line += o.str();
      worst_abs = std::max(worst_abs, d);
      worst_rel = std::max(worst_rel, rel);
      // docs/losses.md: forward and gradients equal torchvision to <= 1e-5, relative to the largest
      // value of each tensor (float32 accumulation: the weight gradient sums B*Ho*Wo products
      // and reaches 1e-5 in absolute terms on the 24x80 case).
      EXPECT_LE(rel, 1e-5) << p << what;
    };
    compare("output", out, "output");
    compare("grad input", input.grad(), "grad_input");
    compare("offset", offset.grad(), "grad_offset");
    compare("weight", weight.grad(), "grad_weight");
    if (bias.defined()) compare("bias", bias.grad(), "grad_bias");
    std::cout << p << " " << input.sizes() << " max |diff|" << line.substr(1) << " ("
              << 100 * get("outside_fraction").item<double>() << "% outside, "
              << 100 * get("integer_fraction").item<double>() << "% on integer points)"
              << std::endl;
    all_abs = std::max(all_abs, worst_abs);
    all_rel = std::max(all_rel, worst_rel);
    // The references are not trivial.
    EXPECT_GT(get("output").abs().max().item<double>(), 0.5) << p;
    EXPECT_GT(get("grad_offset").abs().max().item<double>(), 0.1) << p;
  }
  std::cout << "worst over " << cases << " cases: max |diff| " << all_abs << ", relative "
            << all_rel << std::endl;
  EXPECT_GE(cases, 7);
  // The OffsetNet-sized case (64 channels at 24x80, 8 groups) is there.
  EXPECT_EQ(ref.find("case6.input")->sizes(), (std::vector<int64_t>{2, 64, 24, 80}));
  EXPECT_EQ(ref.find("case6.offset")->size(1), 2 * 8 * 9);
  // Case 0 has many samples outside the image; case 1 samples only on integer points,
  // where the offset gradient is one-sided.
  EXPECT_GT(ref.find("case0.outside_fraction")->item<double>(), 0.2);
  EXPECT_EQ(ref.find("case1.integer_fraction")->item<double>(), 1.0);
  EXPECT_GT(ref.find("case1.outside_fraction")->item<double>(), 0.2);
}

// Without autograd the columns are sampled in one pass (deform_conv2d_direct): the same
// torchvision forward, in float and double, from NCHW and from channels-last inputs.
TEST_F(DeformConvReference, WithoutGradientTheOnePassColumnsMatchTorchvision) {
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "cases.rcvc").string());
  torch::NoGradGuard no_grad;
  ASSERT_TRUE(switches().direct_deform.load());
  int cases = 0;
  double worst = 0;
  for (;; ++cases) {
    const std::string p = "case" + std::to_string(cases) + ".";
    if (!ref.find(p + "input")) break;
    auto get = [&](const std::string& name) { return *ref.find(p + name); };
    const int64_t stride = get("stride").item<int64_t>(), padding = get("padding").item<int64_t>(),
                  dilation = get("dilation").item<int64_t>();
    const torch::Tensor bias = get("has_bias").item<int64_t>() ? get("bias") : torch::Tensor();
    const torch::Tensor theirs = get("output");
    const double scale = theirs.abs().max().item<double>();
    for (auto dtype : {torch::kFloat, torch::kDouble}) {
      for (bool channels_last : {false, true}) {
        torch::Tensor input = get("input").to(dtype), offset = get("offset").to(dtype);
        if (channels_last) {
          input = input.contiguous(torch::MemoryFormat::ChannelsLast);
          offset = offset.contiguous(torch::MemoryFormat::ChannelsLast);
        }
        const torch::Tensor out =
            deform_conv2d(input, offset, get("weight").to(dtype),
                          bias.defined() ? bias.to(dtype) : bias, stride, padding, dilation);
        ASSERT_EQ(out.sizes(), theirs.sizes()) << p;
        ASSERT_EQ(out.scalar_type(), dtype);
        // The one pass ran: its product leaves channels-last memory (the grid_sample
        // path's 1x1 convolution of NCHW columns does not).
        EXPECT_TRUE(out.is_contiguous(torch::MemoryFormat::ChannelsLast)) << p;
        const double rel = max_abs(out.to(torch::kFloat), theirs) / scale;
        worst = std::max(worst, rel);
        // float32 as the autograd path (<= 1e-5 of the largest value); float64 to the
        // reference's own float32 rounding.
        EXPECT_LE(rel, dtype == torch::kFloat ? 1e-5 : 1e-6)
            << p << (dtype == torch::kFloat ? " float" : " double")
            << (channels_last ? " channels-last" : "");
      }
    }
  }
  std::cout << "one-pass columns over " << cases << " cases, float and double: max |diff| / max "
            << worst << std::endl;
  EXPECT_GE(cases, 7);
}

// --------------------------------------------------------------------------
// Reductions to conv2d

TEST(DeformConv, ZeroOffsetsEqualConv2d) {
  torch::manual_seed(3);
  struct Config {
    int64_t C, O, H, W, G, k, stride, padding, dilation;
  };
  for (const Config& c : {Config{8, 5, 9, 11, 4, 3, 1, 1, 1}, Config{6, 4, 12, 10, 2, 3, 2, 2, 2},
                          Config{3, 2, 7, 7, 1, 1, 1, 0, 1}, Config{4, 3, 16, 9, 4, 5, 3, 2, 1}}) {
    torch::Tensor x = torch::randn({2, c.C, c.H, c.W});
    torch::Tensor w = torch::randn({c.O, c.C, c.k, c.k});
    torch::Tensor b = torch::randn({c.O});
    torch::Tensor conv = torch::conv2d(x, w, b, c.stride, c.padding, c.dilation);
    torch::Tensor off = torch::zeros({2, 2 * c.G * c.k * c.k, conv.size(2), conv.size(3)});
    torch::Tensor dcn = deform_conv2d(x, off, w, b, c.stride, c.padding, c.dilation);
    EXPECT_LE(max_abs(dcn, conv), 1e-5) << "C " << c.C << " k " << c.k << " stride " << c.stride;
  }
}

TEST(DeformConv, OffsetOfOneRowEqualsConvOfInputShiftedUp) {
  torch::manual_seed(4);
  const int64_t B = 2, C = 8, H = 10, W = 12, G = 4;
  torch::Tensor x = torch::randn({B, C, H, W});
  torch::Tensor w = torch::randn({6, C, 3, 3});
  // shifted[y] = x[y + 1], zero below the last row.
  torch::Tensor shifted = torch::cat({x.slice(2, 1), torch::zeros({B, C, 1, W})}, 2);
  torch::Tensor conv = torch::conv2d(shifted, w, {}, 1, 1);
  torch::Tensor dcn = deform_conv2d(x, constant_offset(B, G, 3, H, W, 1.0, 0.0), w, {}, 1, 1);
  // Every row but the top one: there conv2d reads its zero padding where the shifted
  // sampling reads row 0.
  EXPECT_LE(max_abs(dcn.slice(2, 1), conv.slice(2, 1)), 1e-5);
  EXPECT_GT(max_abs(dcn.slice(2, 0, 1), conv.slice(2, 0, 1)), 0.1);
  // And one column to the left: conv2d of the input shifted right.
  torch::Tensor right = torch::cat({torch::zeros({B, C, H, 1}), x.slice(3, 0, W - 1)}, 3);
  torch::Tensor dcn_left = deform_conv2d(x, constant_offset(B, G, 3, H, W, 0.0, -1.0), w, {}, 1, 1);
  EXPECT_LE(
      max_abs(dcn_left.slice(3, 0, W - 1), torch::conv2d(right, w, {}, 1, 1).slice(3, 0, W - 1)),
      1e-5);
}

// --------------------------------------------------------------------------
// Gradients

TEST(DeformConv, OffsetGradientIsNonzeroForTexturedInput) {
  torch::manual_seed(5);
  const int64_t B = 2, C = 8, H = 12, W = 14, G = 2;
  torch::Tensor x = texture(B, C, H, W);
  torch::Tensor w = torch::randn({4, C, 3, 3});
  torch::Tensor off = (torch::rand({B, 2 * G * 9, H, W}) - 0.5).requires_grad_();
  deform_conv2d(x, off, w, {}, 1, 1).sum().backward();
  const torch::Tensor g = off.grad().abs();
  EXPECT_GT(g.mean().item<double>(), 0.1);
  // Only taps sampling the zero border can have no gradient; they are few.
  EXPECT_GT((g > 1e-6).to(torch::kFloat).mean().item<double>(), 0.8);
}

TEST(DeformConv, GradientsMatchFiniteDifferencesInDouble) {
  torch::manual_seed(6);
  const auto f64 = torch::TensorOptions().dtype(torch::kDouble);
  const int64_t B = 1, C = 4, H = 6, W = 7, G = 2;
  torch::Tensor x = torch::randn({B, C, H, W}, f64).requires_grad_();
  torch::Tensor w = torch::randn({3, C, 3, 3}, f64).requires_grad_();
  torch::Tensor b = torch::randn({3}, f64).requires_grad_();
  // Fractional parts in [0.2, 0.8]: a step of 1e-6 never crosses a pixel line.
  torch::Tensor off = (torch::randint(-2, 3, {B, 2 * G * 9, H, W}, f64) + 0.2 +
                       0.6 * torch::rand({B, 2 * G * 9, H, W}, f64))
                          .requires_grad_();
  torch::Tensor up = torch::randn({B, 3, H, W}, f64);
  auto loss = [&] { return (deform_conv2d(x, off, w, b, 1, 1) * up).sum(); };
  loss().backward();
  torch::NoGradGuard no_grad;
  const double h = 1e-6;
  int checked = 0;
  for (torch::Tensor* t : {&x, &off, &w, &b}) {
    torch::Tensor flat = t->view({-1});
    torch::Tensor grad = t->grad().view({-1});
    for (int64_t i = 0; i < flat.numel(); i += std::max<int64_t>(1, flat.numel() / 25)) {
      const double v = flat[i].item<double>();
      flat[i] = v + h;
      const double plus = loss().item<double>();
      flat[i] = v - h;
      const double minus = loss().item<double>();
      flat[i] = v;
      const double numeric = (plus - minus) / (2 * h);
      EXPECT_NEAR(grad[i].item<double>(), numeric, 1e-6 * (1 + std::abs(numeric)))
          << "tensor "
          << (t == &x     ? "input"
              : t == &off ? "offset"
              : t == &w   ? "weight"
                          : "bias")
          << " element " << i;
      ++checked;
    }
  }
  EXPECT_GT(checked, 80);
}

// --------------------------------------------------------------------------
// Errors

TEST(DeformConv, BadShapesThrowErrorsNamingTheProblem) {
  torch::Tensor x = torch::randn({2, 6, 8, 8});
  torch::Tensor w = torch::randn({4, 6, 3, 3});
  torch::Tensor b = torch::randn({4});
  torch::Tensor good = torch::zeros({2, 2 * 3 * 9, 8, 8});  // G = 3
  EXPECT_NO_THROW(deform_conv2d(x, good, w, b));

  std::string err = error_of([&] { deform_conv2d(x, torch::zeros({2, 17, 8, 8}), w, b); });
  EXPECT_NE(err.find("offset has 17 channels"), std::string::npos) << err;
  // G = 4 does not divide C = 6.
  err = error_of([&] { deform_conv2d(x, torch::zeros({2, 2 * 4 * 9, 8, 8}), w, b); });
  EXPECT_NE(err.find("not divisible by the deformable groups G = 4"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x, torch::zeros({2, 2 * 3 * 9, 7, 8}), w, b); });
  EXPECT_NE(err.find("offset spatial size 7x8 differs from the output size 8x8"), std::string::npos)
      << err;
  // Stride 2 halves the output; full-size offsets are then wrong.
  err = error_of([&] { deform_conv2d(x, good, w, b, 2); });
  EXPECT_NE(err.find("output size 4x4"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x, torch::zeros({1, 2 * 3 * 9, 8, 8}), w, b); });
  EXPECT_NE(err.find("offset batch 1"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x, good, torch::randn({4, 5, 3, 3}), b); });
  EXPECT_NE(err.find("expects 5 input channels"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x, good, w, torch::randn({5})); });
  EXPECT_NE(err.find("bias [5] must be [4]"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x[0], good, w, b); });
  EXPECT_NE(err.find("input must be [B, C, H, W]"), std::string::npos) << err;
  err = error_of([&] { deform_conv2d(x, good.to(torch::kDouble), w, b); });
  EXPECT_NE(err.find("one dtype"), std::string::npos) << err;
}

// --------------------------------------------------------------------------
// Module

TEST(DeformConv, ModuleRegistersWeightAndBiasWithConvInit) {
  torch::manual_seed(7);
  DeformConv2d dc(DeformConv2dOptions(64, 32));
  const auto params = dc->named_parameters();
  ASSERT_EQ(params.size(), 2u);
  EXPECT_EQ(params["weight"].sizes(), (std::vector<int64_t>{32, 64, 3, 3}));
  EXPECT_EQ(params["bias"].sizes(), (std::vector<int64_t>{32}));
  EXPECT_EQ(dc->offset_channels(8), 144);
  // kaiming_uniform(a = sqrt(5)): U(-b, b) with b = 1/sqrt(fan_in), std b/sqrt(3).
  const double bound = 1.0 / std::sqrt(64.0 * 9.0);
  EXPECT_LE(dc->weight.abs().max().item<double>(), bound);
  EXPECT_NEAR(dc->weight.std().item<double>(), bound / std::sqrt(3.0), 0.02 * bound);
  EXPECT_LE(dc->bias.abs().max().item<double>(), bound);
  EXPECT_GT(dc->bias.abs().max().item<double>(), 0.5 * bound);
}

TEST(DeformConv, ModuleReusesOneOffsetOnTwoFeatureMaps) {
  torch::manual_seed(8);
  DeformConv2d dc(DeformConv2dOptions(16, 8).stride(1).padding(2).dilation(2));
  const int64_t B = 2, H = 10, W = 12;
  torch::Tensor off = (torch::randn({B, dc->offset_channels(4), H, W})).requires_grad_();
  torch::Tensor f1 = torch::randn({B, 16, H, W}), f2 = torch::randn({B, 16, H, W});
  torch::Tensor y1 = dc->forward(f1, off), y2 = dc->forward(f2, off);
  EXPECT_EQ(y1.sizes(), (std::vector<int64_t>{B, 8, H, W}));
  EXPECT_LE(max_abs(y1, deform_conv2d(f1, off, dc->weight, dc->bias, 1, 2, 2)), 1e-6);
  EXPECT_LE(max_abs(dc->forward(f1.clone(), off), y1), 1e-6);
  EXPECT_GT(max_abs(y1, y2), 0.1);
  // The DFA loss: gradients reach the shared offsets and the weights through both maps.
  (y1 - y2).pow(2).mean().backward();
  EXPECT_GT(off.grad().abs().sum().item<double>(), 0.0);
  EXPECT_GT(dc->weight.grad().abs().sum().item<double>(), 0.0);
  // Any spatial size works; the channel count must match.
  EXPECT_EQ(
      dc->forward(torch::randn({1, 16, 5, 7}), torch::zeros({1, dc->offset_channels(1), 5, 7}))
          .sizes(),
      (std::vector<int64_t>{1, 8, 5, 7}));
  const std::string err = error_of([&] { dc->forward(torch::randn({B, 12, H, W}), off); });
  EXPECT_NE(err.find("input must be [B, 16, H, W]"), std::string::npos) << err;
}

// --------------------------------------------------------------------------
// Cost

TEST(DeformConv, DfaSizedCallIsFastAndAllocatesFewHundredMegabytes) {
  configure_threads(0);
  torch::manual_seed(9);
  const int64_t B = 4, C = 64, H = 48, W = 160, G = 8;
  torch::Tensor x = torch::randn({B, C, H, W}).requires_grad_();
  torch::Tensor off = torch::randn({B, 2 * G * 9, H, W}).requires_grad_();
  DeformConv2d dc(DeformConv2dOptions(C, C));
  auto step = [&] {
    x.mutable_grad() = torch::Tensor();
    off.mutable_grad() = torch::Tensor();
    dc->zero_grad();
    dc->forward(x, off).sum().backward();
  };
  step();  // warm-up: thread pool, first-touch of allocations

  static PeakCpuAllocator counting(c10::GetCPUAllocator());
  c10::Allocator* previous = c10::GetCPUAllocator();
  c10::SetCPUAllocator(&counting);
  counting.reset();
  double best_ms = 1e9, forward_ms = 1e9;
  for (int i = 0; i < 3; ++i) {
    x.mutable_grad() = torch::Tensor();
    off.mutable_grad() = torch::Tensor();
    dc->zero_grad();
    const auto t0 = std::chrono::steady_clock::now();
    torch::Tensor y = dc->forward(x, off);
    const auto t1 = std::chrono::steady_clock::now();
    y.sum().backward();
    const auto t2 = std::chrono::steady_clock::now();
    forward_ms = std::min(forward_ms, std::chrono::duration<double, std::milli>(t1 - t0).count());
    best_ms = std::min(best_ms, std::chrono::duration<double, std::milli>(t2 - t0).count());
  }
  c10::SetCPUAllocator(previous);
  const double peak_mb = static_cast<double>(counting.peak()) / (1 << 20);
  std::cout << "[4, 64, 48, 160], G = 8, k = 3: forward " << forward_ms
            << " ms, forward + backward " << best_ms << " ms, peak tensor memory " << peak_mb
            << " MiB (" << torch::get_num_threads() << " threads)" << std::endl;
  // The sampled im2col matrix alone is 4*64*9*48*160 floats = 68 MiB; with its gradient and
  // oneDNN's reorders the call peaked at 258 MiB on the 2-core development machine.
  EXPECT_GT(peak_mb, 68.0);
  EXPECT_LT(peak_mb, 350.0);
  // The time is printed, not asserted (speed is bench_train_step's, docs/speed.md): ~850 ms
  // forward + backward on the 2-core development machine, ~700 of them page faults on freshly
  // mmapped buffers (150 ms when glibc keeps them, GLIBC_TUNABLES=glibc.malloc.mmap_threshold).
  ASSERT_TRUE(x.grad().defined() && off.grad().defined());
  EXPECT_GT(off.grad().abs().sum().item<double>(), 0.0);
}
