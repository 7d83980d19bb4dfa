#include "rcvc_depth/core/nets/depth_decoder.h"

#include <ATen/Parallel.h>
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

std::atomic<int64_t>& one_channel_kernel_runs() {
  static std::atomic<int64_t> n{0};
  return n;
}

namespace nn = torch::nn;
namespace F = torch::nn::functional;

namespace {

constexpr auto kChannelsLast = at::MemoryFormat::ChannelsLast;

// ReflectionPad2d(1)'s source index of padded index p (0 .. n + 1) on an axis of n >= 2.
inline int64_t reflect_index(int64_t p, int64_t n) {
  const int64_t i = p - 1;
  return i < 0 ? -i : (i >= n ? 2 * n - 2 - i : i);
}

bool can_reflect(const torch::Tensor& x) { return x.size(2) >= 2 && x.size(3) >= 2; }

// A padded convolution input built in one pass (one parallel region over its rows): the
// channels-last [B, C1 + C2, H + 2, W + 2] buffer whose pixel (py, px) holds, in channels
// [0, C1), `a` at the reflected pixel (ry, rx) of the H x W map, halved when `a` is the
// half-size map that a 2x nearest upsample enlarges (a_half), and in channels [C1, C1 + C2)
// `b` (may be undefined) at (ry, rx). That is ReflectionPad2d(1) of cat(upsample(a), b), or
// of a alone: copies only, so the values are exactly those of the separate ops (which made
// six passes and three allocations a level: the upsample, the two interior copies, the four
// border strips). Both inputs channels-last float (copied so when they are not).
torch::Tensor gather_padded(torch::Tensor a, bool a_half, torch::Tensor b) {
  a = a.contiguous(kChannelsLast);
  const int64_t B = a.size(0), c1 = a.size(1);
  const int64_t H = a_half ? 2 * a.size(2) : a.size(2), W = a_half ? 2 * a.size(3) : a.size(3);
  const int64_t c2 = b.defined() ? b.size(1) : 0;
  if (c2 > 0) {
    b = b.contiguous(kChannelsLast);
    TORCH_CHECK(b.size(0) == B && b.size(2) == H && b.size(3) == W,
                "DepthDecoder: skip feature of ", b.sizes(), " does not fit the upsampled ", H, "x",
                W);
  }
  const int64_t c = c1 + c2, Wp = W + 2;
  torch::Tensor buf = torch::empty({B, c, H + 2, Wp}, a.options().memory_format(kChannelsLast));
  const float* pa = a.data_ptr<float>();
  const float* pb = c2 > 0 ? b.data_ptr<float>() : nullptr;
  float* out = buf.data_ptr<float>();
  const int64_t aw = a.size(3), ah = a.size(2);
  const int64_t rows = B * (H + 2);
  const int64_t grain = std::max<int64_t>(1, 32768 / (Wp * c));  // small maps: one thread
  at::parallel_for(0, rows, grain, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t n = r / (H + 2), ry = reflect_index(r % (H + 2), H);
      const float* arow = pa + (n * ah + (a_half ? ry / 2 : ry)) * aw * c1;
      const float* brow = c2 > 0 ? pb + (n * H + ry) * W * c2 : nullptr;
      float* dst = out + r * Wp * c;
      for (int64_t px = 0; px < Wp; ++px, dst += c) {
        const int64_t rx = reflect_index(px, W);
        std::memcpy(dst, arow + (a_half ? rx / 2 : rx) * c1, c1 * sizeof(float));
        if (c2 > 0) std::memcpy(dst + c1, brow + rx * c2, c2 * sizeof(float));
      }
    }
  });
  return buf;
}

torch::Tensor reflect_pad(const torch::Tensor& x) {
  // Smaller maps: ReflectionPad2d's own error.
  if (!can_reflect(x)) return torch::reflection_pad2d(x, {1, 1, 1, 1});
  return gather_padded(x, false, torch::Tensor());
}

// The padded input of (upconv, i, 1): ELU(y) upsampled 2x (nearest) in channels [0, C1),
// the encoder skip (may be undefined) in the channels after. (ELU in place on the small map,
// before the gather; an ELU or a copy straight into the 2 x 2 blocks of the buffer, through a
// 6-d strided view, measured 2-3x slower.)
torch::Tensor upsample_cat_padded(torch::Tensor y, const torch::Tensor& skip) {
  torch::elu_(y);
  return gather_padded(y, true, skip);
}

// The one-channel head (switches().one_channel_kernel): out[r * W + x] = bias + the dot
// product of the weight (channels-last [1, C, 3, 3]: per kernel row ky, 3 x C values in
// (kx, c) order) with the padded input's rows y + ky at pixels x .. x + 2, which in a
// channels-last [B, C, H + 2, W + 2] buffer are 3 x C contiguous values. Rows r0 .. r1 of
// the B x H output rows; C a multiple of 8. Four pixels share each weight load.
__attribute__((target("avx2,fma"))) void one_channel_rows(const float* in, const float* w,
                                                          float bias, float* out, int64_t C,
                                                          int64_t H, int64_t W, int64_t r0,
                                                          int64_t r1) {
  const int64_t Wp = W + 2, L = 3 * C;
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t n = r / H, y = r % H;
    const float* rows[3];
    for (int k = 0; k < 3; ++k) rows[k] = in + (n * (H + 2) + y + k) * Wp * C;
    float* o = out + r * W;
    int64_t x = 0;
    for (; x + 4 <= W; x += 4) {
      __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
      for (int k = 0; k < 3; ++k) {
        const float* p = rows[k] + x * C;
        const float* wk = w + k * L;
        for (int64_t j = 0; j < L; j += 8) {
          const __m256 wv = _mm256_loadu_ps(wk + j);
          a0 = _mm256_fmadd_ps(_mm256_loadu_ps(p + j), wv, a0);
          a1 = _mm256_fmadd_ps(_mm256_loadu_ps(p + C + j), wv, a1);
          a2 = _mm256_fmadd_ps(_mm256_loadu_ps(p + 2 * C + j), wv, a2);
          a3 = _mm256_fmadd_ps(_mm256_loadu_ps(p + 3 * C + j), wv, a3);
        }
      }
      // Lane sums: hadd(hadd(a0, a1), hadd(a2, a3)) holds each pixel's sum of lanes 0-3 in
      // its low half and of lanes 4-7 in its high half, in pixel order.
      const __m256 s = _mm256_hadd_ps(_mm256_hadd_ps(a0, a1), _mm256_hadd_ps(a2, a3));
      const __m128 t = _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
      _mm_storeu_ps(o + x, _mm_add_ps(t, _mm_set1_ps(bias)));
    }
    for (; x < W; ++x) {  // the last W % 4 pixels
      __m256 a = _mm256_setzero_ps();
      for (int k = 0; k < 3; ++k) {
        const float* p = rows[k] + x * C;
        for (int64_t j = 0; j < L; j += 8)
          a = _mm256_fmadd_ps(_mm256_loadu_ps(p + j), _mm256_loadu_ps(w + k * L + j), a);
      }
      const __m128 h = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps(a, 1));
      const __m128 q = _mm_hadd_ps(h, h);
      o[x] = bias + _mm_cvtss_f32(_mm_hadd_ps(q, q));
    }
  }
}

bool cpu_has_avx2_fma() {
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
}

// The head's convolution by the one-channel kernel, when it applies (see the header); else
// undefined (the caller convolves through PackedConv).
torch::Tensor one_channel_conv(const torch::Tensor& padded, const torch::Tensor& weight_cl,
                               const torch::Tensor& bias) {
  if (!switches().one_channel_kernel || !switches().onednn_inference ||
      torch::GradMode::is_enabled() || !cpu_has_avx2_fma() || !weight_cl.defined() ||
      !bias.defined() || padded.dim() != 4 || !padded.device().is_cpu() ||
      padded.scalar_type() != torch::kFloat || weight_cl.scalar_type() != torch::kFloat ||
      bias.scalar_type() != torch::kFloat || weight_cl.size(0) != 1 || weight_cl.size(2) != 3 ||
      weight_cl.size(3) != 3 || padded.size(1) % 8 != 0 || weight_cl.size(1) != padded.size(1) ||
      padded.size(2) < 3 || padded.size(3) < 3 || !weight_cl.is_contiguous(kChannelsLast))
    return torch::Tensor();
  const torch::Tensor in = padded.contiguous(kChannelsLast);
  const int64_t B = in.size(0), C = in.size(1), H = in.size(2) - 2, W = in.size(3) - 2;
  torch::Tensor out = torch::empty({B, 1, H, W}, in.options());
  const float* pin = in.data_ptr<float>();
  const float* pw = weight_cl.data_ptr<float>();
  const float b = bias.data_ptr<float>()[0];
  float* pout = out.data_ptr<float>();
  const int64_t grain = std::max<int64_t>(1, 65536 / (W * 9 * C));  // small maps: one thread
  at::parallel_for(0, B * H, grain, [&](int64_t r0, int64_t r1) {
    one_channel_rows(pin, pw, b, pout, C, H, W, r0, r1);
  });
  one_channel_kernel_runs().fetch_add(1, std::memory_order_relaxed);
  return out;
}

}  // namespace

Conv3x3Impl::Conv3x3Impl(int64_t in_channels, int64_t out_channels) {
  pad_ = register_module("pad", nn::ReflectionPad2d(nn::ReflectionPad2dOptions(1)));
  conv_ = register_module("conv", nn::Conv2d(nn::Conv2dOptions(in_channels, out_channels, 3)));
}

torch::Tensor Conv3x3Impl::forward(const torch::Tensor& x) { return conv_(pad_(x)); }

torch::Tensor Conv3x3Impl::forward_padded(const torch::Tensor& padded) {
  if (conv_->options.out_channels() == 1) {
    torch::Tensor y = one_channel_conv(padded, weight_cl_, conv_->bias);
    if (y.defined()) return y;
  }
  // The same convolution as conv_ (stride 1, no padding): with a channels-last weight,
  // conv2d no longer converts the weight to the input's layout on every call.
  return inference_conv2d(padded, weight_cl_.defined() ? weight_cl_ : conv_->weight, conv_->bias, 1,
                          0, &packed_, false);
}

void Conv3x3Impl::set_inference_weight(bool on) {
  torch::NoGradGuard no_grad;
  packed_.clear();
  if (!on) {
    weight_cl_ = torch::Tensor();
  } else if (weight_cl_.defined() && weight_cl_.sizes() == conv_->weight.sizes() &&
             (!weight_cl_.is_inference() || c10::InferenceMode::is_enabled())) {
    weight_cl_.copy_(conv_->weight);  // a refresh after the weights changed: in place
  } else {
    weight_cl_ = conv_->weight.detach().contiguous(kChannelsLast);
  }
}

ConvBlockImpl::ConvBlockImpl(int64_t in_channels, int64_t out_channels) {
  conv_ = register_module("conv", Conv3x3(in_channels, out_channels));
  register_module("nonlin", nn::ELU());
}

torch::Tensor ConvBlockImpl::forward(const torch::Tensor& x) { return torch::elu(conv_(x)); }

torch::Tensor ConvBlockImpl::conv_padded(const torch::Tensor& padded) {
  return conv_->forward_padded(padded);
}

const std::vector<int64_t>& DepthDecoderImpl::num_ch_dec() {
  static const std::vector<int64_t> ch{16, 32, 64, 128, 256};
  return ch;
}

DepthDecoderImpl::DepthDecoderImpl(std::vector<int64_t> num_ch_enc, std::vector<int> scales)
    : num_ch_enc_(std::move(num_ch_enc)), scales_(std::move(scales)) {
  if (num_ch_enc_.size() != 5) throw std::invalid_argument("DepthDecoder: need 5 encoder channels");
  for (int s : scales_) {
    if (s < 0 || s > 3) throw std::invalid_argument("DepthDecoder: scales must be in 0..3");
  }
  const auto& dec = num_ch_dec();
  upconv0_.resize(5, nullptr);
  upconv1_.resize(5, nullptr);
  dispconv_.resize(4, nullptr);
  // Registration order is Monodepth2's OrderedDict order: (upconv,4,0), (upconv,4,1), ...,
  // (upconv,0,1), then (dispconv,s) for each scale; ModuleList names them 0, 1, 2, ...
  nn::ModuleList list;
  for (int i = 4; i >= 0; --i) {
    upconv0_[i] = ConvBlock(i == 4 ? num_ch_enc_[4] : dec[i + 1], dec[i]);
    upconv1_[i] = ConvBlock(dec[i] + (i > 0 ? num_ch_enc_[i - 1] : 0), dec[i]);
    list->push_back(upconv0_[i]);
    list->push_back(upconv1_[i]);
  }
  for (int s : scales_) {
    dispconv_[s] = Conv3x3(dec[s], 1);
    list->push_back(dispconv_[s]);
  }
  register_module("decoder", list);
}

DepthDecoderOutput DepthDecoderImpl::forward(const std::vector<torch::Tensor>& features) {
  TORCH_CHECK(features.size() == 5, "DepthDecoder: expected 5 encoder features, got ",
              features.size());
  DepthDecoderOutput out;
  out.disp.resize(4);
  out.features.resize(5);
  torch::Tensor x = features[4];
  for (int i = 4; i >= 0; --i) {
    x = upconv0_[i](training_layout(x));
    x = F::interpolate(x, F::InterpolateFuncOptions()
                              .scale_factor(std::vector<double>{2.0, 2.0})
                              .mode(torch::kNearest));
    if (i > 0) x = torch::cat({x, features[i - 1]}, 1);
    x = upconv1_[i](training_layout(x));
    out.features[i] = x;
    if (i < 4 && !dispconv_[i].is_empty()) {
      out.disp[i] = torch::sigmoid(dispconv_[i](x));
    }
  }
  return out;
}

void DepthDecoderImpl::set_inference_weights(bool on) {
  for (auto* convs : {&upconv0_, &upconv1_}) {
    for (auto& c : *convs) c->set_inference_weight(on);
  }
  for (auto& c : dispconv_) {
    if (!c.is_empty()) c->set_inference_weight(on);
  }
  inference_stamp_ = on ? weights_stamp(*this) : WeightsStamp();
}

DepthDecoderOutput DepthDecoderImpl::forward_inference(const std::vector<torch::Tensor>& features) {
  TORCH_CHECK(features.size() == 5, "DepthDecoder: expected 5 encoder features, got ",
              features.size());
  TORCH_CHECK(!torch::GradMode::is_enabled(), "DepthDecoder::forward_inference: grad mode is on");
  // The channels-last weights, taken when missing or when the weights changed since.
  if (inference_stamp_.empty() || inference_stamp_ != weights_stamp(*this)) {
    set_inference_weights(true);
  }
  DepthDecoderOutput out;
  out.disp.resize(4);
  out.features.resize(5);
  torch::Tensor xp = reflect_pad(features[4]);  // padded input of (upconv, 4, 0)
  for (int i = 4; i >= 0; --i) {
    const torch::Tensor skip = i > 0 ? features[i - 1] : torch::Tensor();
    const torch::Tensor buf = upsample_cat_padded(upconv0_[i]->conv_padded(xp), skip);
    // (upconv, i, 1), ELU in place, padded once for both of its readers: (dispconv, i)
    // and (upconv, i-1, 0). (An elu_out straight into the padded buffer measured ~4x
    // slower than the in-place ELU and the copy together.)
    torch::Tensor x = upconv1_[i]->conv_padded(buf);
    out.features[i] = torch::elu_(x);
    xp = reflect_pad(x);
    if (i < 4 && !dispconv_[i].is_empty()) {
      out.disp[i] = dispconv_[i]->forward_padded(xp).sigmoid_().contiguous();
    }
  }
  return out;
}

void DepthDecoderImpl::init_disparity_bias(double sigmoid_value) {
  TORCH_CHECK(sigmoid_value > 0 && sigmoid_value < 1,
              "init_disparity_bias: the sigmoid value must be in (0, 1)");
  torch::NoGradGuard no_grad;
  const double logit = std::log(sigmoid_value / (1.0 - sigmoid_value));
  for (auto& c : dispconv_) {
    if (c.is_empty()) continue;
    for (auto& kv : c->named_parameters()) {
      if (kv.key() == "conv.bias") kv.value().fill_(logit);
    }
  }
}

}  // namespace core
}  // namespace rcvc_depth
