#include "rcvc_depth/core/nets/depth_decoder.h"

#include <stdexcept>

namespace rcvc_depth {
namespace core {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

Conv3x3Impl::Conv3x3Impl(int64_t in_channels, int64_t out_channels) {
  pad_ = register_module("pad", nn::ReflectionPad2d(nn::ReflectionPad2dOptions(1)));
  conv_ = register_module("conv", nn::Conv2d(nn::Conv2dOptions(in_channels, out_channels, 3)));
}

torch::Tensor Conv3x3Impl::forward(const torch::Tensor& x) { return conv_(pad_(x)); }

ConvBlockImpl::ConvBlockImpl(int64_t in_channels, int64_t out_channels) {
  conv_ = register_module("conv", Conv3x3(in_channels, out_channels));
  register_module("nonlin", nn::ELU());
}

torch::Tensor ConvBlockImpl::forward(const torch::Tensor& x) { return torch::elu(conv_(x)); }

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
    x = upconv0_[i](x);
    x = F::interpolate(x, F::InterpolateFuncOptions()
                              .scale_factor(std::vector<double>{2.0, 2.0})
                              .mode(torch::kNearest));
    if (i > 0) x = torch::cat({x, features[i - 1]}, 1);
    x = upconv1_[i](x);
    out.features[i] = x;
    if (i < 4 && !dispconv_[i].is_empty()) {
      out.disp[i] = torch::sigmoid(dispconv_[i](x));
    }
  }
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
