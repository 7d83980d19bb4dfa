#include "rcvc_depth/core/geometry/depth_image.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <vector>

namespace rcvc_depth {
namespace core {

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

bool in_range(float z, double min_depth, double max_depth) {
  return std::isfinite(z) && z > 0.0f && (min_depth <= 0.0 || z >= min_depth) &&
         (max_depth <= 0.0 || z <= max_depth);
}

void require_depth(const cv::Mat& depth, const char* who) {
  if (depth.type() != CV_32FC1) throw std::invalid_argument(std::string(who) + ": need CV_32FC1");
}

}  // namespace

PinholeIntrinsics crop_and_resize(const PinholeIntrinsics& in, const cv::Rect& crop, int out_width,
                                  int out_height) {
  const cv::Rect r = crop.area() > 0 ? crop : cv::Rect(0, 0, in.width, in.height);
  if (r.width <= 0 || r.height <= 0 || out_width <= 0 || out_height <= 0)
    throw std::invalid_argument("crop_and_resize: empty crop or output size");
  const double sx = static_cast<double>(out_width) / r.width;
  const double sy = static_cast<double>(out_height) / r.height;
  PinholeIntrinsics out;
  out.width = out_width;
  out.height = out_height;
  out.fx = in.fx * sx;
  out.fy = in.fy * sy;
  out.cx = (in.cx - r.x + 0.5) * sx - 0.5;
  out.cy = (in.cy - r.y + 0.5) * sy - 0.5;
  return out;
}

void invalidate_out_of_range(cv::Mat& depth, double min_depth, double max_depth) {
  require_depth(depth, "invalidate_out_of_range");
  for (int v = 0; v < depth.rows; ++v) {
    float* row = depth.ptr<float>(v);
    for (int u = 0; u < depth.cols; ++u)
      if (!in_range(row[u], min_depth, max_depth)) row[u] = kNaN;
  }
}

void invalidate_depth_edges(cv::Mat& depth, double threshold) {
  require_depth(depth, "invalidate_depth_edges");
  if (!(threshold > 0)) return;
  const cv::Mat in = depth.clone();
  auto edge = [threshold](float a, float b) {
    return std::isfinite(b) && b > 0 && std::abs(a - b) > threshold * std::min(a, b);
  };
  for (int v = 0; v < in.rows; ++v) {
    const float* row = in.ptr<float>(v);
    const float* up = in.ptr<float>(std::max(0, v - 1));
    const float* down = in.ptr<float>(std::min(in.rows - 1, v + 1));
    float* out = depth.ptr<float>(v);
    for (int u = 0; u < in.cols; ++u) {
      const float z = row[u];
      if (!std::isfinite(z) || z <= 0) continue;
      if (edge(z, row[std::max(0, u - 1)]) || edge(z, row[std::min(in.cols - 1, u + 1)]) ||
          edge(z, up[u]) || edge(z, down[u])) {
        out[u] = kNaN;
      }
    }
  }
}

cv::Mat backproject(const cv::Mat& depth, const PinholeIntrinsics& K, int decimation,
                    double min_depth, double max_depth) {
  require_depth(depth, "backproject");
  if (!K.valid()) throw std::invalid_argument("backproject: invalid intrinsics");
  const int d = std::max(1, decimation);
  cv::Mat xyz(decimated_size(depth.rows, d), decimated_size(depth.cols, d), CV_32FC3);
  const double inv_fx = 1.0 / K.fx, inv_fy = 1.0 / K.fy;
  for (int i = 0; i < xyz.rows; ++i) {
    const int v = i * d;
    const float* drow = depth.ptr<float>(v);
    cv::Vec3f* out = xyz.ptr<cv::Vec3f>(i);
    const double ry = (v - K.cy) * inv_fy;
    for (int j = 0; j < xyz.cols; ++j) {
      const int u = j * d;
      const float z = drow[u];
      if (!in_range(z, min_depth, max_depth)) {
        out[j] = cv::Vec3f(kNaN, kNaN, kNaN);
        continue;
      }
      out[j] =
          cv::Vec3f(static_cast<float>((u - K.cx) * inv_fx * z), static_cast<float>(ry * z), z);
    }
  }
  return xyz;
}

cv::Mat colorize_inverse_depth(const cv::Mat& depth, double min_depth, double max_depth,
                               bool automatic) {
  require_depth(depth, "colorize_inverse_depth");
  double lo = min_depth, hi = max_depth;
  if (automatic) {
    std::vector<float> valid;
    valid.reserve(depth.total());
    for (int v = 0; v < depth.rows; ++v) {
      const float* row = depth.ptr<float>(v);
      for (int u = 0; u < depth.cols; ++u)
        if (in_range(row[u], 0.0, 0.0)) valid.push_back(row[u]);
    }
    if (!valid.empty()) {
      auto pct = [&valid](double p) {
        auto it = valid.begin() + static_cast<std::ptrdiff_t>(p * (valid.size() - 1));
        std::nth_element(valid.begin(), it, valid.end());
        return static_cast<double>(*it);
      };
      lo = pct(0.02);
      hi = pct(0.98);
    }
  }
  if (!(lo > 0.0)) lo = 1e-3;
  if (!(hi > lo)) hi = lo * 1.001;
  const double inv_lo = 1.0 / lo, inv_hi = 1.0 / hi;
  cv::Mat level(depth.size(), CV_8UC1);
  cv::Mat invalid(depth.size(), CV_8UC1, cv::Scalar(0));
  for (int v = 0; v < depth.rows; ++v) {
    const float* row = depth.ptr<float>(v);
    uint8_t* out = level.ptr<uint8_t>(v);
    uint8_t* bad = invalid.ptr<uint8_t>(v);
    for (int u = 0; u < depth.cols; ++u) {
      if (!in_range(row[u], 0.0, 0.0)) {
        out[u] = 0;
        bad[u] = 255;
        continue;
      }
      const double t = (1.0 / row[u] - inv_hi) / (inv_lo - inv_hi);
      out[u] = cv::saturate_cast<uint8_t>(255.0 * std::clamp(t, 0.0, 1.0));
    }
  }
  cv::Mat bgr;
  cv::applyColorMap(level, bgr, cv::COLORMAP_TURBO);
  bgr.setTo(cv::Scalar::all(0), invalid);
  return bgr;
}

}  // namespace core
}  // namespace rcvc_depth
