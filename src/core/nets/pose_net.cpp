#include "rcvc_depth/core/nets/pose_net.h"

#include "rcvc_depth/core/geometry/pose.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

PoseNetImpl::PoseNetImpl(int num_layers) {
  // Module names are the checkpoint components, so a Monodepth2 import loads directly.
  encoder = register_module("pose_encoder", ResnetEncoder(num_layers, 2));
  decoder = register_module("pose", PoseDecoder(encoder->num_ch_enc(), 1, 2));
}

namespace {

// Monodepth2's order: the pair in temporal order (source first for earlier frames).
torch::Tensor ordered_pair(const torch::Tensor& target, const torch::Tensor& source, int frame_id) {
  return frame_id < 0 ? torch::cat({source, target}, 1) : torch::cat({target, source}, 1);
}

}  // namespace

torch::Tensor PoseNetImpl::transform(const torch::Tensor& target, const torch::Tensor& source,
                                     int frame_id) {
  auto [axisangle, translation] = predict(ordered_pair(target, source, frame_id));
  return transformation_from_parameters(axisangle.select(1, 0), translation.select(1, 0),
                                        frame_id < 0);
}

std::map<int, torch::Tensor> PoseNetImpl::transforms(const torch::Tensor& target,
                                                     const std::map<int, torch::Tensor>& sources,
                                                     InputMemo<PoseParameters>* memo) {
  // The pairs in temporal order; those the memo knows are taken from it, the others go
  // through one forward (one each when batch norm follows the batch).
  std::vector<int> ids;
  std::vector<torch::Tensor> pairs;
  for (const auto& [f, source] : sources) {
    ids.push_back(f);
    pairs.push_back(ordered_pair(target, source, f));
  }
  auto predict_all = [&](const std::vector<torch::Tensor>& todo) {
    std::vector<PoseParameters> r;
    if (todo.size() < 2 || !frames_independent(*this)) {
      for (const auto& pair : todo) r.push_back(predict(pair));
      return r;
    }
    const PoseParameters all = predict(torch::cat(todo, 0));
    const int64_t b = target.size(0);
    for (int64_t k = 0; k < int64_t(todo.size()); ++k)
      r.emplace_back(all.first.narrow(0, k * b, b), all.second.narrow(0, k * b, b));
    return r;
  };
  const std::vector<PoseParameters> params = recall_or_compute(memo, pairs, predict_all);
  std::map<int, torch::Tensor> T;
  for (size_t k = 0; k < ids.size(); ++k) {
    const PoseParameters& p = params[k];
    T[ids[k]] =
        transformation_from_parameters(p.first.select(1, 0), p.second.select(1, 0), ids[k] < 0);
  }
  return T;
}

bool PoseNetImpl::takes_inference_path() const {
  return switches().onednn_inference && !torch::GradMode::is_enabled() && !is_training() &&
         !encoder->is_training() && !decoder->is_training();
}

PoseParameters PoseNetImpl::predict(const torch::Tensor& pair) {
  if (takes_inference_path()) {
    return decoder->forward_inference({encoder->forward_inference(pair).back()});
  }
  return decoder->forward({encoder->forward(pair).back()});
}

}  // namespace core
}  // namespace rcvc_depth
