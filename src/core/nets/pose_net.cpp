#include "rcvc_depth/core/nets/pose_net.h"

#include "rcvc_depth/core/nets/layout.h"
#include "rcvc_depth/core/pose.h"

namespace rcvc_depth {
namespace core {

PoseNetImpl::PoseNetImpl(int num_layers) {
  // Module names are the checkpoint components, so a Monodepth2 import loads directly.
  encoder = register_module("pose_encoder", ResnetEncoder(num_layers, 2));
  decoder = register_module("pose", PoseDecoder(encoder->num_ch_enc(), 1, 2));
}

torch::Tensor PoseNetImpl::transform(const torch::Tensor& target, const torch::Tensor& source,
                                     int frame_id) {
  const torch::Tensor pair =
      frame_id < 0 ? torch::cat({source, target}, 1) : torch::cat({target, source}, 1);
  auto [axisangle, translation] = predict(pair);
  return transformation_from_parameters(axisangle.select(1, 0), translation.select(1, 0),
                                        frame_id < 0);
}

bool PoseNetImpl::takes_inference_path() const {
  return onednn_inference_enabled() && !torch::GradMode::is_enabled() && !is_training() &&
         !encoder->is_training() && !decoder->is_training();
}

std::pair<torch::Tensor, torch::Tensor> PoseNetImpl::predict(const torch::Tensor& pair) {
  if (takes_inference_path()) {
    return decoder->forward_inference({encoder->forward_inference(pair).back()});
  }
  return decoder->forward({encoder->forward(pair).back()});
}

}  // namespace core
}  // namespace rcvc_depth
