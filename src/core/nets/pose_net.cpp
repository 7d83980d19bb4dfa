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
  std::map<int, torch::Tensor> T;
  // The pairs in temporal order; those the memo knows are taken from it, the others go
  // through one forward (one each when batch norm follows the batch).
  std::map<int, torch::Tensor> pairs;
  std::map<int, PoseParameters> params;
  std::vector<int> todo;
  for (const auto& [f, source] : sources) {
    pairs[f] = ordered_pair(target, source, f);
    const PoseParameters* known = memo ? memo->find(pairs[f]) : nullptr;
    if (known) {
      params[f] = *known;
    } else {
      todo.push_back(f);
    }
  }
  if (todo.size() > 1 && frames_independent(*this)) {
    std::vector<torch::Tensor> batch;
    for (int f : todo) batch.push_back(pairs[f]);
    const PoseParameters all = predict(torch::cat(batch, 0));
    const int64_t b = target.size(0);
    for (size_t k = 0; k < todo.size(); ++k) {
      params[todo[k]] = {all.first.narrow(0, int64_t(k) * b, b),
                         all.second.narrow(0, int64_t(k) * b, b)};
    }
  } else {
    for (int f : todo) params[f] = predict(pairs[f]);
  }
  for (int f : todo) {
    if (memo) memo->add(pairs[f], params[f]);
  }
  for (const auto& [f, p] : params) {
    T[f] = transformation_from_parameters(p.first.select(1, 0), p.second.select(1, 0), f < 0);
  }
  return T;
}

bool PoseNetImpl::takes_inference_path() const {
  return onednn_inference_enabled() && !torch::GradMode::is_enabled() && !is_training() &&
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
