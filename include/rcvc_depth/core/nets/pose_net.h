// PoseNet (Monodepth2's separate pose network): a two-image ResNet encoder and the pose
// decoder, giving the rigid transform between a target frame and a source frame.
#pragma once

#include <torch/torch.h>

#include <map>
#include <vector>

#include "rcvc_depth/core/adapt/forward_memo.h"
#include "rcvc_depth/core/nets/pose_decoder.h"
#include "rcvc_depth/core/nets/resnet_encoder.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

class PoseNetImpl : public torch::nn::Module {
 public:
  explicit PoseNetImpl(int num_layers = 18);

  // T [B, 4, 4] mapping target-camera points into the source camera. As Monodepth2, the
  // pair is fed in temporal order (source first when frame_id < 0) and the transform is
  // inverted for earlier frames.
  torch::Tensor transform(const torch::Tensor& target, const torch::Tensor& source, int frame_id);
  // transform(target, source, id) for each (id, source): the pairs in one batch when
  // frames_independent(*this) (eval mode or frozen batch norm; the same values up to
  // convolution rounding), one forward each otherwise. `memo` (optional, no autograd):
  // pairs it has seen (as fed, in temporal order) are taken from it, the others added.
  std::map<int, torch::Tensor> transforms(const torch::Tensor& target,
                                          const std::map<int, torch::Tensor>& sources,
                                          InputMemo<PoseParameters>* memo = nullptr);

  // (axisangle, translation) [B, 2, 1, 3] of an image pair [B, 6, H, W] (transform's
  // input). In eval mode with grad mode off, while switches().onednn_inference, the
  // inference path (ResnetEncoder/PoseDecoder::forward_inference: folded batch norm,
  // retaken whenever the weights changed; oneDNN convolutions, channels-last): the
  // module forward's values up to convolution rounding. Otherwise the module forward.
  PoseParameters predict(const torch::Tensor& pair);
  bool takes_inference_path() const;

  ResnetEncoder encoder{nullptr};
  PoseDecoder decoder{nullptr};
};
TORCH_MODULE(PoseNet);

}  // namespace core
}  // namespace rcvc_depth
