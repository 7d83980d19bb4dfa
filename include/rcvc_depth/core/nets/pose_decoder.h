// Monodepth2's pose decoder: squeeze 1x1, two 3x3 convs, 1x1 to 6 values per frame,
// spatial mean, scaled by 0.01 into axis-angle and translation. Names: "net.0" .. "net.3".
#pragma once

#include <torch/torch.h>

#include <utility>
#include <vector>

#include "rcvc_depth/core/nets/conv_kernels.h"

namespace rcvc_depth {
namespace core {

class PoseDecoderImpl : public torch::nn::Module {
 public:
  PoseDecoderImpl(std::vector<int64_t> num_ch_enc, int num_input_features = 1,
                  int num_frames_to_predict_for = 2, int stride = 1);

  // last_features: the last encoder feature of each input ([B, C, h, w] each).
  // Returns (axisangle, translation), each [B, frames, 1, 3].
  std::pair<torch::Tensor, torch::Tensor> forward(const std::vector<torch::Tensor>& last_features);
  // The same for inference (grad mode off; PoseNet uses it in eval mode): every
  // convolution on oneDNN (inference_conv2d), ReLUs in place. Equal to forward() up to
  // the convolutions' rounding.
  std::pair<torch::Tensor, torch::Tensor> forward_inference(
      const std::vector<torch::Tensor>& last_features);

 private:
  // The convolutions and the output head of both forwards; `inference`: through
  // inference_conv2d with in-place ReLUs.
  std::pair<torch::Tensor, torch::Tensor> run(const std::vector<torch::Tensor>& last_features,
                                              bool inference);

  int num_frames_;
  torch::nn::Conv2d squeeze_{nullptr}, pose0_{nullptr}, pose1_{nullptr}, pose2_{nullptr};
  // Prepacked oneDNN forms of the four (inference; repacked when the weights change).
  PackedConv packed_[4];
};
TORCH_MODULE(PoseDecoder);

}  // namespace core
}  // namespace rcvc_depth
