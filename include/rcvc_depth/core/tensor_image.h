// A one-channel map from LibTorch as an OpenCV image: [H, W], [1, H, W] or [1, 1, H, W],
// any device and floating type, copied into a CV_32FC1 cv::Mat (depth, error maps).
#pragma once

#include <torch/torch.h>

#include <cstring>
#include <opencv2/core.hpp>
#include <stdexcept>

namespace rcvc_depth {
namespace core {

inline cv::Mat tensor_to_mat(const torch::Tensor& map) {
  const torch::Tensor m = map.squeeze().to(torch::kCPU, torch::kFloat32).contiguous();
  if (m.dim() != 2) throw std::invalid_argument("tensor_to_mat: not a single-channel map");
  cv::Mat out(static_cast<int>(m.size(0)), static_cast<int>(m.size(1)), CV_32FC1);
  std::memcpy(out.data, m.data_ptr<float>(), out.total() * sizeof(float));
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
