#include "rcvc_depth/core/train/loss_plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {

void plot_losses(const std::vector<std::vector<double>>& rows,
                 const std::vector<std::string>& names, const std::string& path) {
  const int W = 900, H = 420, L = 60, R = 160, T = 20, B = 40;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  if (rows.size() < 2) return;
  double lo = 1e9, hi = -1e9;
  for (const auto& r : rows) {
    for (size_t k = 1; k < r.size(); ++k) {
      if (r[k] > 0) {
        lo = std::min(lo, std::log10(r[k]));
        hi = std::max(hi, std::log10(r[k]));
      }
    }
  }
  if (!(hi > lo)) hi = lo + 1;
  const double x0 = rows.front()[0], x1 = std::max(rows.back()[0], x0 + 1);
  auto px = [&](double x) { return int(L + (W - L - R) * (x - x0) / (x1 - x0)); };
  auto py = [&](double v) { return int(T + (H - T - B) * (hi - std::log10(v)) / (hi - lo)); };
  const cv::Scalar colours[] = {{0, 0, 0},     {200, 0, 0},   {0, 150, 0},   {0, 0, 220},
                                {150, 0, 150}, {0, 150, 150}, {120, 120, 0}, {80, 80, 200}};
  cv::rectangle(img, {L, T}, {W - R, H - B}, cv::Scalar(180, 180, 180));
  for (size_t k = 1; k < names.size(); ++k) {
    const cv::Scalar c = colours[(k - 1) % 8];
    for (size_t i = 1; i < rows.size(); ++i) {
      if (rows[i - 1][k] > 0 && rows[i][k] > 0) {
        cv::line(img, {px(rows[i - 1][0]), py(rows[i - 1][k])}, {px(rows[i][0]), py(rows[i][k])}, c,
                 1, cv::LINE_AA);
      }
    }
    cv::putText(img, names[k], {W - R + 10, T + 18 * int(k)}, cv::FONT_HERSHEY_SIMPLEX, 0.45, c, 1);
  }
  char buf[64];
  std::snprintf(buf, sizeof(buf), "1e%.1f", hi);
  cv::putText(img, buf, {5, T + 10}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0});
  std::snprintf(buf, sizeof(buf), "1e%.1f", lo);
  cv::putText(img, buf, {5, H - B}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0});
  std::snprintf(buf, sizeof(buf), "step %.0f .. %.0f (log-scale losses)", x0, x1);
  cv::putText(img, buf, {L, H - 12}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0});
  kitti::write_png_atomic(path, img);
}

}  // namespace core
}  // namespace rcvc_depth
