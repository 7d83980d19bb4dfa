// What a real camera does to the light a renderer computes: optics blur, vignetting, white
// balance, gamma, a gray sensor, noise. Applied to a rendered 8-bit RGB frame; the default
// is the ideal camera (the frame unchanged).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

namespace rcvc_depth {
namespace core {
namespace synth {

struct SensorConfig {
  double blur = 0.0;        // Gaussian blur of the optics, sigma in pixels (0: none)
  double vignetting = 0.0;  // relative fall-off of the light at the image corners
  double exposure = 1.0;    // gain on the light (an auto-exposure's level; > 1 saturates the sky)
  Eigen::Vector3f white_balance = Eigen::Vector3f::Ones();  // RGB gains
  double gamma = 1.0;       // response: out = in^(1 / gamma)
  bool gray = false;        // one luminance channel, replicated to R, G and B
  double noise = 0.0;       // std of Gaussian noise per pixel and frame (1 = white)
  bool ideal() const;
  std::string describe() const;
};

// Applies `sensor` to `rgb` (CV_8UC3, RGB) in place; `seed` draws the frame's noise.
void apply_sensor(const SensorConfig& sensor, uint64_t seed, cv::Mat* rgb);

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
