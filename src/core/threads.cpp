#include "rcvc_depth/core/threads.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <thread>

namespace rcvc_depth {
namespace core {

int hardware_threads() { return std::max(1u, std::thread::hardware_concurrency()); }

int configure_threads(int requested) {
  const int n = requested > 0 ? requested : hardware_threads();
  at::set_num_threads(n);
  return at::get_num_threads();
}

}  // namespace core
}  // namespace rcvc_depth
