// Comparing two evaluations of the objective (tests of paths that must keep its terms).
#pragma once

#include <algorithm>
#include <cmath>

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/train/objective.h"

namespace rcvc_test {

// Every inference convolution on one kernel (the prepacked one) while in scope. Tests that
// compare two ways of computing the same terms (frames sharing a forward or each its own, a
// memo or none) meet batch sizes and sizes in another order on each side, so the measured
// choice may give one side a Winograd convolution and the other a direct one: their ~1e-6
// rounding difference (test_nets) then grows to ~1e-5 in the smoothness and photometric
// terms of an untrained network (measured: 5e-7, 1.6e-5, 8.7e-7 over three runs of
// Objective.FramesOfAWindowShareForwardsAndKeepTheTerms). What such a test checks is the
// sharing, with the kernels held equal.
class OneConvKernel {
 public:
  OneConvKernel() : before_(rcvc_depth::core::switches().forced_conv_kernel.load()) {
    rcvc_depth::core::switches().forced_conv_kernel =
        static_cast<int>(rcvc_depth::core::ConvKernel::kPrepacked);
  }
  ~OneConvKernel() { rcvc_depth::core::switches().forced_conv_kernel = before_; }
  OneConvKernel(const OneConvKernel&) = delete;
  OneConvKernel& operator=(const OneConvKernel&) = delete;

 private:
  int before_;
};

// The largest difference between a's and b's terms (total, L_ph, L_sm, L_RE, L_DF, L_VDA;
// relative to b's) and their poses of frames -1 and 1 (absolute).
inline double worst_term_difference(const rcvc_depth::core::LossTerms& a,
                                    const rcvc_depth::core::LossTerms& b) {
  using rcvc_depth::core::LossTerms;
  double worst = 0;
  for (auto t : {&LossTerms::total, &LossTerms::photometric, &LossTerms::smoothness,
                 &LossTerms::re, &LossTerms::df, &LossTerms::vda}) {
    const double x = (a.*t).item<double>(), y = (b.*t).item<double>();
    worst = std::max(worst, std::abs(x - y) / std::max(std::abs(y), 1e-12));
  }
  for (int f : {-1, 1})
    worst = std::max(worst, (a.poses.at(f) - b.poses.at(f)).abs().max().item<double>());
  return worst;
}

}  // namespace rcvc_test
