// Intra-op thread count for LibTorch (its default on this build is one thread).
#pragma once

#include <cstdint>

namespace rcvc_depth {
namespace core {

// Sets torch's intra-op threads; requested <= 0 means the hardware concurrency.
// Returns the number of threads in effect.
int configure_threads(int requested);

// std::thread::hardware_concurrency(), at least 1.
int hardware_threads();

// The number of threads that at::parallel_for, called from this library's code, spreads
// `n` independent items over (the library's kernels split their rows that way; 1 where
// its translation units were compiled without OpenMP). At most configure_threads'.
int parallel_for_threads(int64_t n);

// For programs that run LibTorch on a small shared CPU, first thing in main():
// keeps freed buffers in the process (fresh pages for LibTorch's large temporaries made
// steps several times slower) and makes idle OpenMP threads sleep instead of spin
// (OpenMP reads OMP_WAIT_POLICY when it loads, so the program re-executes itself once
// with it set; an explicit setting wins).
void prepare_process(char** argv);

}  // namespace core
}  // namespace rcvc_depth
