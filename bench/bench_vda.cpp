// Time and peak memory of the fast VDA loss (forward + backward) on 640x192 clouds
// (n = 122 880 points per cloud, 40 x 24 x 40 = 38 400 voxels).
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>

#include "bench_util.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/threads.h"

int main() {
  using namespace rcvc_depth::core;
  const int threads = configure_threads(0);
  torch::manual_seed(0);
  const int64_t n = 640 * 192;
  torch::Tensor base = torch::randn({1, 3, n}) * torch::tensor({8.0f, 1.5f, 15.0f}).view({1, 3, 1});
  base.select(1, 2).add_(20.0);
  torch::Tensor pt = base.clone().requires_grad_(true);
  torch::Tensor ps = (base + 0.3 * torch::randn_like(base)).requires_grad_(true);
  const VoxelGridConfig cfg;
  vda_loss(pt, ps, cfg).backward();  // warm-up
  const long before = rcvc_bench::vm_hwm_kb();
  const int runs = 20;
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < runs; ++i) {
    pt.grad().zero_();
    ps.grad().zero_();
    vda_loss(pt, ps, cfg).backward();
  }
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() /
      runs;
  std::printf(
      "bench_vda: n = %ld points per cloud, %ld voxels, %d threads: %.2f ms per "
      "forward+backward, peak RSS %.1f MB (grew %.1f MB over the runs)\n",
      static_cast<long>(n), static_cast<long>(cfg.cells()), threads, ms,
      rcvc_bench::vm_hwm_kb() / 1024.0, (rcvc_bench::vm_hwm_kb() - before) / 1024.0);
  return 0;
}
