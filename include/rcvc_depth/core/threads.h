// Intra-op thread count for LibTorch (its default on this build is one thread).
#pragma once

namespace rcvc_depth {
namespace core {

// Sets torch's intra-op threads; requested <= 0 means the hardware concurrency.
// Returns the number of threads in effect.
int configure_threads(int requested);

// std::thread::hardware_concurrency(), at least 1.
int hardware_threads();

}  // namespace core
}  // namespace rcvc_depth
