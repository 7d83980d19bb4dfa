// Tensor comparisons the tests share (LibTorch).
#pragma once

#include <torch/torch.h>

namespace rcvc_test {

// max |a - b| over every element (a and b broadcast as LibTorch does).
inline double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).abs().max().item<double>();
}

}  // namespace rcvc_test
