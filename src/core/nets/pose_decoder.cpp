#include "rcvc_depth/core/nets/pose_decoder.h"

#include "rcvc_depth/core/nets/conv_kernels.h"

namespace rcvc_depth {
namespace core {

namespace nn = torch::nn;

PoseDecoderImpl::PoseDecoderImpl(std::vector<int64_t> num_ch_enc, int num_input_features,
                                 int num_frames_to_predict_for, int stride)
    : num_frames_(num_frames_to_predict_for) {
  squeeze_ = nn::Conv2d(nn::Conv2dOptions(num_ch_enc.back(), 256, 1));
  pose0_ =
      nn::Conv2d(nn::Conv2dOptions(num_input_features * 256, 256, 3).stride(stride).padding(1));
  pose1_ = nn::Conv2d(nn::Conv2dOptions(256, 256, 3).stride(stride).padding(1));
  pose2_ = nn::Conv2d(nn::Conv2dOptions(256, 6 * num_frames_, 1));
  nn::ModuleList net(squeeze_, pose0_, pose1_, pose2_);
  register_module("net", net);
}

std::pair<torch::Tensor, torch::Tensor> PoseDecoderImpl::forward(
    const std::vector<torch::Tensor>& last_features) {
  return run(last_features, false);
}

std::pair<torch::Tensor, torch::Tensor> PoseDecoderImpl::forward_inference(
    const std::vector<torch::Tensor>& last_features) {
  TORCH_CHECK(!torch::GradMode::is_enabled(), "PoseDecoder::forward_inference: grad mode is on");
  return run(last_features, true);
}

std::pair<torch::Tensor, torch::Tensor> PoseDecoderImpl::run(
    const std::vector<torch::Tensor>& last_features, bool inference) {
  auto conv_relu = [inference](torch::nn::Conv2d& c, PackedConv* packed, const torch::Tensor& x) {
    return inference ? inference_conv2d(x, c, packed, true) : torch::relu(c(x));
  };
  std::vector<torch::Tensor> squeezed;
  for (const auto& f : last_features) squeezed.push_back(conv_relu(squeeze_, &packed_[0], f));
  torch::Tensor out = inference && squeezed.size() == 1 ? squeezed[0] : torch::cat(squeezed, 1);
  out = conv_relu(pose0_, &packed_[1], out);
  out = conv_relu(pose1_, &packed_[2], out);
  out = inference ? inference_conv2d(out, pose2_, &packed_[3], false) : pose2_(out);
  out = 0.01 * out.mean(3).mean(2).view({-1, num_frames_, 1, 6});
  return {out.slice(3, 0, 3), out.slice(3, 3, 6)};
}

}  // namespace core
}  // namespace rcvc_depth
