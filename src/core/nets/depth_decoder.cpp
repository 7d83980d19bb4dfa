#include "rcvc_depth/core/nets/depth_decoder.h"

#include <cmath>
#include <stdexcept>

#include "rcvc_depth/core/nets/layout.h"

namespace rcvc_depth {
namespace core {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

namespace {

constexpr auto kChannelsLast = at::MemoryFormat::ChannelsLast;

// An uninitialised channels-last [B, c, h + 2, w + 2] buffer: a padded convolution input.
torch::Tensor padded_buffer(const torch::Tensor& like, int64_t c, int64_t h, int64_t w) {
  return torch::empty({like.size(0), c, h + 2, w + 2}, like.options().memory_format(kChannelsLast));
}

// Channels [c0, c0 + c) of a padded buffer without its one-pixel border.
torch::Tensor interior(const torch::Tensor& buf, int64_t c0, int64_t c) {
  return buf.narrow(1, c0, c).narrow(2, 1, buf.size(2) - 2).narrow(3, 1, buf.size(3) - 2);
}

// ReflectionPad2d(1)'s border from the interior (at least 2 x 2): column -1 is column 1,
// column w is column w - 2, then whole rows likewise (the corners follow).
void reflect_border(const torch::Tensor& buf) {
  const int64_t H = buf.size(2), W = buf.size(3);
  const torch::Tensor rows = buf.narrow(2, 1, H - 2);
  rows.select(3, 0).copy_(rows.select(3, 2));
  rows.select(3, W - 1).copy_(rows.select(3, W - 3));
  buf.select(2, 0).copy_(buf.select(2, 2));
  buf.select(2, H - 1).copy_(buf.select(2, H - 3));
}

bool can_reflect(const torch::Tensor& x) { return x.size(2) >= 2 && x.size(3) >= 2; }

torch::Tensor reflect_pad(const torch::Tensor& x) {
  // Smaller maps: ReflectionPad2d's own error.
  if (!can_reflect(x)) return torch::reflection_pad2d(x, {1, 1, 1, 1});
  torch::Tensor buf = padded_buffer(x, x.size(1), x.size(2), x.size(3));
  interior(buf, 0, x.size(1)).copy_(x);
  reflect_border(buf);
  return buf;
}

// The padded input of (upconv, i, 1): ELU(y) upsampled 2x (nearest) in channels [0, C1),
// the encoder skip (may be undefined) in the channels after. (ELU in place on the small map,
// then the channels-last upsample kernel and a copy: an ELU or a copy straight into the 2 x 2
// blocks of the buffer, through a 6-d strided view, measured 2-3x slower.)
torch::Tensor upsample_cat_padded(torch::Tensor y, const torch::Tensor& skip) {
  const int64_t c1 = y.size(1), h = y.size(2), w = y.size(3);
  const int64_t c2 = skip.defined() ? skip.size(1) : 0;
  torch::Tensor buf = padded_buffer(y, c1 + c2, 2 * h, 2 * w);
  torch::elu_(y);
  interior(buf, 0, c1)
      .copy_(F::interpolate(y, F::InterpolateFuncOptions()
                                   .scale_factor(std::vector<double>{2.0, 2.0})
                                   .mode(torch::kNearest)));
  if (c2 > 0) interior(buf, c1, c2).copy_(skip);
  reflect_border(buf);
  return buf;
}

}  // namespace

Conv3x3Impl::Conv3x3Impl(int64_t in_channels, int64_t out_channels) {
  pad_ = register_module("pad", nn::ReflectionPad2d(nn::ReflectionPad2dOptions(1)));
  conv_ = register_module("conv", nn::Conv2d(nn::Conv2dOptions(in_channels, out_channels, 3)));
}

torch::Tensor Conv3x3Impl::forward(const torch::Tensor& x) { return conv_(pad_(x)); }

torch::Tensor Conv3x3Impl::forward_padded(const torch::Tensor& padded) {
  // The same convolution as conv_ (stride 1, no padding): with a channels-last weight,
  // conv2d no longer converts the weight to the input's layout on every call.
  return inference_conv2d(padded, weight_cl_.defined() ? weight_cl_ : conv_->weight, conv_->bias, 1,
                          0);
}

void Conv3x3Impl::set_inference_weight(bool on) {
  torch::NoGradGuard no_grad;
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
