// Comparing two evaluations of the objective (tests of paths that must keep its terms).
#pragma once

#include <algorithm>
#include <cmath>

#include "rcvc_depth/core/objective.h"

namespace rcvc_test {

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
