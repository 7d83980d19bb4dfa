#include "rcvc_depth/core/nets/resnet_encoder.h"

#include <stdexcept>
#include <string>

#include "rcvc_depth/core/nets/conv_kernels.h"

namespace rcvc_depth {
namespace core {

namespace nn = torch::nn;

FoldedConv fold_conv_bn(const nn::Conv2d& conv, const nn::BatchNorm2d& bn, bool channels_last) {
  FoldedConv f;
  refold_conv_bn(conv, bn, channels_last, &f);
  return f;
}

void refold_conv_bn(const nn::Conv2d& conv, const nn::BatchNorm2d& bn, bool channels_last,
                    FoldedConv* f) {
  torch::NoGradGuard no_grad;
  const auto& bo = bn->options;
  torch::Tensor scale = bn->weight / torch::sqrt(bn->running_var + bo.eps());
  const auto format = channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous;
  // The folded weight is written in place when its tensor fits (a refold after an
  // optimiser step: no 45 MB of new allocations per ResNet-18). An inference tensor
  // (folded under c10::InferenceMode) can only be rewritten inside InferenceMode.
  const bool reuse = f->weight.defined() && f->weight.sizes() == conv->weight.sizes() &&
                     f->weight.is_contiguous(format) &&
                     (!f->weight.is_inference() || c10::InferenceMode::is_enabled());
  if (!reuse)
    f->weight = torch::empty(conv->weight.sizes(), conv->weight.options().memory_format(format));
  at::mul_out(f->weight, conv->weight, scale.view({-1, 1, 1, 1}));
  torch::Tensor conv_bias = conv->bias.defined() ? conv->bias : torch::zeros_like(bn->running_mean);
  f->bias = bn->bias + (conv_bias - bn->running_mean) * scale;
  f->packed.clear();  // packed from the weights before (rewritten in place above)
  const auto& co = conv->options;
  f->stride = co.stride()->at(0);
  f->padding = (co.kernel_size()->at(0) - 1) / 2;  // every ResNet conv pads to keep size/stride
}

torch::Tensor apply_folded(const FoldedConv& f, const torch::Tensor& x, bool relu) {
  return inference_conv2d(x, f.weight, f.bias, f.stride, f.padding, &f.packed, relu);
}

namespace detail {
namespace {

nn::Conv2d conv(int64_t in, int64_t out, int64_t k, int64_t stride, int64_t pad) {
  return nn::Conv2d(nn::Conv2dOptions(in, out, k).stride(stride).padding(pad).bias(false));
}

}  // namespace

ResidualBlockImpl::ResidualBlockImpl(int64_t inplanes, int64_t planes, int64_t stride,
                                     bool bottleneck) {
  const int64_t expansion = bottleneck ? 4 : 1;
  if (bottleneck) {
    convs_ = {conv(inplanes, planes, 1, 1, 0), conv(planes, planes, 3, stride, 1),
              conv(planes, planes * expansion, 1, 1, 0)};
  } else {
    convs_ = {conv(inplanes, planes, 3, stride, 1), conv(planes, planes, 3, 1, 1)};
  }
  for (size_t k = 0; k < convs_.size(); ++k) {
    const int64_t ch = convs_[k]->options.out_channels();
    bns_.push_back(nn::BatchNorm2d(ch));
    register_module("conv" + std::to_string(k + 1), convs_[k]);
    register_module("bn" + std::to_string(k + 1), bns_[k]);
  }
  if (stride != 1 || inplanes != planes * expansion) {
    down_conv_ = conv(inplanes, planes * expansion, 1, stride, 0);
    down_bn_ = nn::BatchNorm2d(planes * expansion);
    register_module("downsample", nn::Sequential(down_conv_, down_bn_));
  }
}

torch::Tensor ResidualBlockImpl::forward(torch::Tensor x) {
  const size_t n = convs_.size();
  torch::Tensor identity = x;
  torch::Tensor out = x;
  for (size_t k = 0; k < n; ++k) {
    out = bns_[k](convs_[k](out));
    if (k + 1 < n) out = torch::relu(out);
  }
  if (!down_conv_.is_empty()) identity = down_bn_(down_conv_(x));
  return torch::relu(out + identity);
}

torch::Tensor ResidualBlockImpl::forward_inference(const torch::Tensor& x) {
  TORCH_CHECK(!folded_.empty(), "ResidualBlock::forward_inference needs folded batch norm");
  const size_t n = convs_.size();
  torch::Tensor out = x;
  for (size_t k = 0; k < n; ++k) out = apply_folded(folded_[k], out, /*relu=*/k + 1 < n);
  // The residual sum and its ReLU in one pass (ATen's fused add_relu kernel).
  return at::_add_relu_(out, down_conv_.is_empty() ? x : apply_folded(folded_[n], x));
}

void ResidualBlockImpl::fold_batch_norm(bool channels_last) {
  const size_t n = convs_.size();
  folded_.resize(n + (down_conv_.is_empty() ? 0 : 1));  // (a refold rewrites them in place)
  for (size_t k = 0; k < n; ++k) refold_conv_bn(convs_[k], bns_[k], channels_last, &folded_[k]);
  if (!down_conv_.is_empty()) refold_conv_bn(down_conv_, down_bn_, channels_last, &folded_[n]);
}

void ResidualBlockImpl::clear_folded() { folded_.clear(); }

ResNetImpl::ResNetImpl(int num_layers, int64_t in_channels) {
  std::vector<int> blocks;
  bool bottleneck = false;
  switch (num_layers) {
    case 18:
      blocks = {2, 2, 2, 2};
      break;
    case 34:
      blocks = {3, 4, 6, 3};
      break;
    case 50:
      blocks = {3, 4, 6, 3};
      bottleneck = true;
      break;
    default:
      throw std::invalid_argument("ResNet: num_layers must be 18, 34 or 50, got " +
                                  std::to_string(num_layers));
  }
  conv1_ = register_module("conv1", conv(in_channels, 64, 7, 2, 3));
  bn1_ = register_module("bn1", nn::BatchNorm2d(64));
  const int64_t expansion = bottleneck ? 4 : 1;
  int64_t inplanes = 64;
  const int64_t planes[4] = {64, 128, 256, 512};
  for (int l = 0; l < 4; ++l) {
    nn::Sequential layer;
    for (int b = 0; b < blocks[l]; ++b) {
      const int64_t stride = (l > 0 && b == 0) ? 2 : 1;
      ResidualBlock block(inplanes, planes[l], stride, bottleneck);
      inplanes = planes[l] * expansion;
      layer->push_back(block);
      blocks_.push_back(block);
    }
    layers_.push_back(register_module("layer" + std::to_string(l + 1), layer));
  }
}

std::vector<torch::Tensor> ResNetImpl::forward(torch::Tensor x) {
  if (fold_explicit_ && !is_training() && !torch::GradMode::is_enabled()) {
    return forward_inference(x);  // (refolds when the weights changed since)
  }
  std::vector<torch::Tensor> features;
  x = training_layout(x);
  features.push_back(torch::relu(bn1_(conv1_(x))));
  x = torch::max_pool2d(features.back(), 3, 2, 1);
  for (auto& layer : layers_) {
    x = training_layout(x);
    x = layer->forward(x);
    features.push_back(x);
  }
  return features;
}

std::vector<torch::Tensor> ResNetImpl::forward_inference(const torch::Tensor& x) {
  TORCH_CHECK(!torch::GradMode::is_enabled(), "ResNet::forward_inference: grad mode is on");
  ensure_folded(true);
  std::vector<torch::Tensor> features;
  features.push_back(apply_folded(folded_stem_[0], x, /*relu=*/true));
  // Channels-last max pooling is a vectorised kernel (the NCHW one was ~10% of a forward).
  torch::Tensor y = torch::max_pool2d(features.back(), 3, 2, 1);
  size_t b = 0;  // blocks_ holds the blocks of layer1..4 in order
  for (const auto& layer : layers_) {
    for (size_t i = 0; i < layer->size(); ++i) y = blocks_[b++]->forward_inference(y);
    features.push_back(y);
  }
  return features;
}

void ResNetImpl::fold(bool channels_last) {
  folded_stem_.resize(1);
  refold_conv_bn(conv1_, bn1_, channels_last, &folded_stem_[0]);
  for (auto& b : blocks_) b->fold_batch_norm(channels_last);
  folded_channels_last_ = channels_last;
  folded_stamp_ = weights_stamp(*this);
}

void ResNetImpl::fold_batch_norm(bool channels_last) {
  fold(channels_last);
  fold_explicit_ = true;
}

void ResNetImpl::ensure_folded(bool channels_last) {
  if (folded_stem_.empty()) {
    fold(channels_last);
  } else if (folded_stamp_ != weights_stamp(*this)) {
    fold(folded_channels_last_);  // the weights changed (an optimiser step, a load)
  }
}

void ResNetImpl::clear_folded() {
  folded_stem_.clear();
  for (auto& b : blocks_) b->clear_folded();
  folded_stamp_.clear();
  fold_explicit_ = false;
}

}  // namespace detail

ResnetEncoderImpl::ResnetEncoderImpl(int num_layers, int num_input_images)
    : num_layers_(num_layers), num_ch_enc_{64, 64, 128, 256, 512} {
  if (num_input_images < 1 || num_input_images > 2) {
    throw std::invalid_argument("ResnetEncoder: num_input_images must be 1 or 2");
  }
  encoder_ = register_module("encoder", detail::ResNet(num_layers, 3 * num_input_images));
  if (num_layers > 34) {
    for (size_t i = 1; i < num_ch_enc_.size(); ++i) num_ch_enc_[i] *= 4;
  }
}

std::vector<torch::Tensor> ResnetEncoderImpl::forward(const torch::Tensor& image) {
  return encoder_->forward((image - 0.45) / 0.225);
}

std::vector<torch::Tensor> ResnetEncoderImpl::forward_inference(const torch::Tensor& image) {
  TORCH_CHECK(!torch::GradMode::is_enabled(), "ResnetEncoder::forward_inference: grad mode is on");
  // The same normalisation as forward(), computed on a channels-last copy of the image.
  return encoder_->forward_inference((image.contiguous(at::MemoryFormat::ChannelsLast) - 0.45) /
                                     0.225);
}

void ResnetEncoderImpl::fold_batch_norm(bool channels_last) {
  encoder_->fold_batch_norm(channels_last);
}
void ResnetEncoderImpl::clear_folded() { encoder_->clear_folded(); }

}  // namespace core
}  // namespace rcvc_depth
