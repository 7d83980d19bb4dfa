#include "rcvc_depth/core/synth/sensor.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace synth {

bool SensorConfig::ideal() const {
  return blur <= 0.0 && vignetting <= 0.0 && exposure == 1.0 && white_balance == Eigen::Vector3f::Ones() &&
         gamma == 1.0 && !gray && noise <= 0.0;
}

std::string SensorConfig::describe() const {
  char line[200];
  std::snprintf(line, sizeof(line),
                "blur %.2f px, vignetting %.2f, exposure %.2f, white balance %.3f %.3f %.3f, gamma %.2f, %s, "
                "noise %.4f",
                blur, vignetting, exposure, white_balance.x(), white_balance.y(), white_balance.z(), gamma,
                gray ? "gray" : "colour", noise);
  return line;
}

void apply_sensor(const SensorConfig& s, uint64_t seed, cv::Mat* rgb) {
  if (rgb->type() != CV_8UC3) throw std::invalid_argument("apply_sensor: need an 8-bit RGB frame");
  if (s.ideal()) return;
  if (s.gamma <= 0.0) throw std::invalid_argument("apply_sensor: gamma must be > 0");
  cv::Mat f;
  rgb->convertTo(f, CV_32FC3, 1.0 / 255.0);
  if (s.blur > 0.0) cv::GaussianBlur(f, f, cv::Size(0, 0), s.blur, s.blur, cv::BORDER_REFLECT);
  const int W = f.cols, H = f.rows;
  const double cx = 0.5 * (W - 1), cy = 0.5 * (H - 1), r2max = cx * cx + cy * cy;
  const float inv_gamma = static_cast<float>(1.0 / s.gamma);
  Rng rng(seed * 0x9E3779B97F4A7C15ull + 0x5E4504ull);
  for (int v = 0; v < H; ++v) {
    auto* row = f.ptr<cv::Vec3f>(v);
    auto* out = rgb->ptr<cv::Vec3b>(v);
    for (int u = 0; u < W; ++u) {
      // Quadratic fall-off, `vignetting` at the corners.
      const double r2 = ((u - cx) * (u - cx) + (v - cy) * (v - cy)) / r2max;
      const float fall = static_cast<float>((1.0 - s.vignetting * r2) * s.exposure);
      float c[3];
      for (int k = 0; k < 3; ++k) c[k] = std::max(0.0f, row[u][k] * fall * s.white_balance[k]);
      if (s.gray) c[0] = c[1] = c[2] = 0.299f * c[0] + 0.587f * c[1] + 0.114f * c[2];
      float grain = 0.0f;  // a gray sensor's one noise sample for its three channels
      if (s.gray && s.noise > 0.0) grain = static_cast<float>(s.noise * rng.normal());
      for (int k = 0; k < 3; ++k) {
        const float x = std::pow(std::min(c[k], 1.0f), inv_gamma);
        const float n = s.gray || s.noise <= 0.0 ? grain : float(s.noise * rng.normal());
        out[u][k] = cv::saturate_cast<uint8_t>((x + n) * 255.0f);
      }
    }
  }
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
