#include "rcvc_depth/core/eval/metrics.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

namespace rcvc_depth {
namespace core {
namespace {

double median(std::vector<double> v) {
  const size_t n = v.size();
  std::nth_element(v.begin(), v.begin() + n / 2, v.end());
  const double hi = v[n / 2];
  if (n % 2) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + n / 2));  // numpy's median
}

}  // namespace

const std::array<const char*, 7>& DepthMetrics::names() {
  static const std::array<const char*, 7> n = {"abs_rel", "sq_rel", "rmse", "rmse_log",
                                               "a1",      "a2",     "a3"};
  return n;
}

DepthMetrics compute_errors(const std::vector<double>& gt, const std::vector<double>& pred) {
  if (gt.empty() || gt.size() != pred.size()) {
    throw std::invalid_argument("compute_errors: need equally many, and some, values");
  }
  DepthMetrics m;
  const double n = double(gt.size());
  double se = 0, sle = 0;
  for (size_t i = 0; i < gt.size(); ++i) {
    const double g = gt[i], p = pred[i];
    const double thresh = std::max(g / p, p / g);
    m.a1 += thresh < 1.25;
    m.a2 += thresh < 1.25 * 1.25;
    m.a3 += thresh < 1.25 * 1.25 * 1.25;
    se += (g - p) * (g - p);
    sle += (std::log(g) - std::log(p)) * (std::log(g) - std::log(p));
    m.abs_rel += std::abs(g - p) / g;
    m.sq_rel += (g - p) * (g - p) / g;
  }
  m.a1 /= n;
  m.a2 /= n;
  m.a3 /= n;
  m.rmse = std::sqrt(se / n);
  m.rmse_log = std::sqrt(sle / n);
  m.abs_rel /= n;
  m.sq_rel /= n;
  return m;
}

ImageEval evaluate_image(const cv::Mat& gt, const cv::Mat& pred_depth, const EvalOptions& o) {
  CV_Assert(gt.type() == CV_32FC1 && pred_depth.type() == CV_32FC1);
  const int H = gt.rows, W = gt.cols;
  cv::Mat pred = pred_depth;
  if (pred.size() != gt.size()) {  // Monodepth2 resizes the disparity, then inverts
    cv::Mat disp = 1.0 / pred_depth, big;
    cv::resize(disp, big, gt.size(), 0, 0, cv::INTER_LINEAR);
    pred = 1.0 / big;
  }
  int v0 = 0, v1 = H, u0 = 0, u1 = W;
  if (o.garg_crop) {  // Garg et al.'s crop, as Monodepth2's evaluate_depth
    v0 = int(0.40810811 * H);
    v1 = int(0.99189189 * H);
    u0 = int(0.03594771 * W);
    u1 = int(0.96405229 * W);
  }
  std::vector<double> g, p;
  for (int v = v0; v < v1; ++v) {
    const float* gr = gt.ptr<float>(v);
    const float* pr = pred.ptr<float>(v);
    for (int u = u0; u < u1; ++u) {
      if (o.range_mask ? (gr[u] > o.min_depth && gr[u] < o.max_depth) : gr[u] > 0) {
        g.push_back(gr[u]);
        p.push_back(double(pr[u]) * o.scale);
      }
    }
  }
  ImageEval r;
  r.pixels = g.size();
  if (g.empty()) return r;
  if (o.median_scaling) {
    r.ratio = median(g) / median(p);
    for (double& x : p) x *= r.ratio;
  }
  for (double& x : p) x = std::clamp(x, o.min_depth, o.max_depth);
  r.metrics = compute_errors(g, p);
  return r;
}

RatioSummary summarize_ratios(std::vector<double> r) {
  RatioSummary out;
  if (r.empty()) return out;
  std::sort(r.begin(), r.end());
  const size_t n = r.size();
  out.median = n % 2 ? r[n / 2] : 0.5 * (r[n / 2 - 1] + r[n / 2]);
  double mean = 0, var = 0;
  for (double x : r) mean += x / out.median;
  mean /= n;
  for (double x : r) var += (x / out.median - mean) * (x / out.median - mean);
  out.spread = std::sqrt(var / n);
  return out;
}

DepthMetrics mean_metrics(const std::vector<ImageEval>& images) {
  DepthMetrics m;
  size_t n = 0;
  for (const auto& im : images) {
    if (!im.pixels) continue;
    m.abs_rel += im.metrics.abs_rel;
    m.sq_rel += im.metrics.sq_rel;
    m.rmse += im.metrics.rmse;
    m.rmse_log += im.metrics.rmse_log;
    m.a1 += im.metrics.a1;
    m.a2 += im.metrics.a2;
    m.a3 += im.metrics.a3;
    ++n;
  }
  if (n) {
    for (double* x : {&m.abs_rel, &m.sq_rel, &m.rmse, &m.rmse_log, &m.a1, &m.a2, &m.a3}) *x /= n;
  }
  return m;
}

double depth_spread(const cv::Mat& depth) {
  cv::Mat d;
  depth.convertTo(d, CV_32F);
  std::vector<float> v;
  v.reserve(d.total());
  for (int r = 0; r < d.rows; ++r) {
    const float* p = d.ptr<float>(r);
    for (int c = 0; c < d.cols; ++c) {
      if (p[c] > 0 && std::isfinite(p[c])) v.push_back(p[c]);
    }
  }
  if (v.size() < 20) return -1.0;
  auto at = [&v](double q) {
    auto it = v.begin() + std::ptrdiff_t(q * double(v.size() - 1));
    std::nth_element(v.begin(), it, v.end());
    return double(*it);
  };
  return at(0.95) / at(0.05);
}

}  // namespace core
}  // namespace rcvc_depth
