// LibTorch maps and images as OpenCV images. tensor_to_mat: a one-channel map ([H, W],
// [1, H, W] or [1, 1, H, W], any device and floating type) copied into a CV_32FC1 cv::Mat
// (depth, error maps).
#pragma once

#include <torch/torch.h>

#include <cstdint>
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

// An RGB image from LibTorch ([1, 3, H, W] or [3, H, W], values in [0, 1]: a network's input)
// as an 8-bit BGR cv::Mat, each value times 255 rounded to the nearest level and clamped.
inline cv::Mat rgb_tensor_to_bgr8(const torch::Tensor& image) {
  const torch::Tensor t = image.squeeze(0).to(torch::kCPU, torch::kFloat32).contiguous();
  if (t.dim() != 3 || t.size(0) != 3)
    throw std::invalid_argument("rgb_tensor_to_bgr8: not a [1, 3, H, W] or [3, H, W] image");
  const int h = static_cast<int>(t.size(1)), w = static_cast<int>(t.size(2));
  cv::Mat out(h, w, CV_8UC3);
  const float* r = t.data_ptr<float>();
  const float* g = r + static_cast<size_t>(h) * w;
  const float* b = g + static_cast<size_t>(h) * w;
  uint8_t* o = out.data;
  for (size_t i = 0, n = static_cast<size_t>(h) * w; i < n; ++i, o += 3) {
    o[0] = cv::saturate_cast<uint8_t>(b[i] * 255.0f);
    o[1] = cv::saturate_cast<uint8_t>(g[i] * 255.0f);
    o[2] = cv::saturate_cast<uint8_t>(r[i] * 255.0f);
  }
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
