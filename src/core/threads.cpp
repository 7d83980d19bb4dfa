#include "rcvc_depth/core/threads.h"

#include <ATen/Parallel.h>
#include <malloc.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <thread>

namespace rcvc_depth {
namespace core {

int hardware_threads() { return std::max(1u, std::thread::hardware_concurrency()); }

void prepare_process(char** argv) {
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  if (!std::getenv("OMP_WAIT_POLICY")) {
    setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
    execv("/proc/self/exe", argv);  // returns only on failure: then run as we are
  }
}

int parallel_for_threads(int64_t n) {
  std::atomic<int> seen{0};
  at::parallel_for(0, n, 1, [&](int64_t, int64_t) {
    const int mine = 1 << std::min(at::get_thread_num(), 30);
    seen.fetch_or(mine);
  });
  return __builtin_popcount(static_cast<unsigned>(seen.load()));
}

int configure_threads(int requested) {
  const int n = requested > 0 ? requested : hardware_threads();
  at::set_num_threads(n);
  return at::get_num_threads();
}

}  // namespace core
}  // namespace rcvc_depth
