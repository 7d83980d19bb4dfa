// The synthetic training batch of the training benchmarks (bench_speed's train row,
// bench_train_step): smooth images with edges, the two neighbouring frames shifted by a few
// pixels (the objective can work with it; random init is fine for timing), KITTI-like
// intrinsics, and known poses of 0.8 m forward per frame.
#pragma once

#include <torch/torch.h>

#include "rcvc_depth/core/train/dataset.h"

namespace rcvc_bench {

inline rcvc_depth::core::TrainBatch synthetic_batch(int64_t b, int64_t h, int64_t w) {
  torch::manual_seed(3);
  namespace F = torch::nn::functional;
  const torch::Tensor low = torch::rand({b, 3, h / 8, w / 8 + 2});
  torch::Tensor base = F::interpolate(low, F::InterpolateFuncOptions()
                                               .size(std::vector<int64_t>{h, w + 16})
                                               .mode(torch::kBilinear)
                                               .align_corners(false));
  base = (0.7 * base + 0.3 * torch::rand({b, 3, h, w + 16})).clamp(0, 1);
  rcvc_depth::core::TrainBatch batch;
  for (int f : {-1, 0, 1}) batch.images[f] = base.narrow(3, 4 * (f + 1), w).contiguous();
  torch::Tensor K = torch::eye(4).repeat({b, 1, 1});
  K.select(1, 0).select(1, 0).fill_(0.58 * w);
  K.select(1, 1).select(1, 1).fill_(1.92 * h);
  K.select(1, 0).select(1, 2).fill_(0.5 * w);
  K.select(1, 1).select(1, 2).fill_(0.5 * h);
  batch.K = K;
  for (int f : {-1, 1}) {
    torch::Tensor T = torch::eye(4).repeat({b, 1, 1});
    T.select(1, 2).select(1, 3).fill_(-0.8 * f);
    batch.poses[f] = T;
  }
  for (int64_t i = 0; i < b; ++i) batch.indices.push_back(size_t(i));
  return batch;
}

}  // namespace rcvc_bench
