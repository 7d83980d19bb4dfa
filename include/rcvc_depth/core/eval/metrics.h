// Depth evaluation exactly as Monodepth2 computes it: the seven metrics, per-image median
// scaling for mono models, depth capped to [1e-3, 80] m, the Garg crop. The ground truth
// from Velodyne scans: kitti/lidar.h.
#pragma once

#include <Eigen/Core>
#include <array>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {

constexpr double kEvalMinDepth = 1e-3;
constexpr double kEvalMaxDepth = 80.0;

struct DepthMetrics {
  double abs_rel = 0, sq_rel = 0, rmse = 0, rmse_log = 0, a1 = 0, a2 = 0, a3 = 0;
  static const std::array<const char*, 7>& names();
  std::array<double, 7> values() const { return {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3}; }
};

// Monodepth2's compute_errors on matched ground-truth / prediction values.
DepthMetrics compute_errors(const std::vector<double>& gt, const std::vector<double>& pred);

struct EvalOptions {
  bool median_scaling = true;  // mono models: scale each prediction by median(gt)/median(pred)
  double scale = 1.0;          // fixed factor applied first (5.4 for stereo Monodepth2)
  bool garg_crop = false;      // KITTI Eigen-split crop
  // Ground truth counted: in (min_depth, max_depth) (Monodepth2's eigen split), or any
  // gt > 0 (its other splits, e.g. eigen_benchmark on KITTI depth). Predictions are capped
  // to [min_depth, max_depth] either way.
  bool range_mask = true;
  double min_depth = kEvalMinDepth, max_depth = kEvalMaxDepth;
};

struct ImageEval {
  DepthMetrics metrics;
  double ratio = 1.0;  // median scaling ratio used
  size_t pixels = 0;   // valid ground-truth pixels evaluated
};

// One image: gt (CV_32FC1 metres, 0 = none) and a predicted depth of any size (resized
// to gt's with bilinear interpolation of the disparity, as Monodepth2 resizes disp).
ImageEval evaluate_image(const cv::Mat& gt, const cv::Mat& pred_depth, const EvalOptions& o);

// Mean of per-image metrics (Monodepth2 averages images, not pixels).
DepthMetrics mean_metrics(const std::vector<ImageEval>& images);

// Monodepth2's printed "Scaling ratios | med | std": np.median(ratios) (the mean of the two
// middle values for an even count) and np.std(ratios / med) (population std).
struct RatioSummary {
  double median = 0, spread = 0;
};
RatioSummary summarize_ratios(std::vector<double> ratios);  // {0, 0} when empty

// The 95th / 5th percentile ratio of the positive, finite values of a one-channel depth
// map (any depth type; a collapsed prediction gives ~1), -1 when fewer than 20 are valid.
double depth_spread(const cv::Mat& depth);

}  // namespace core
}  // namespace rcvc_depth
