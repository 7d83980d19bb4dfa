#include "rcvc_depth/core/synth/noise.h"

#include <algorithm>
#include <cmath>

namespace rcvc_depth {
namespace core {
namespace synth {
namespace {

inline float lattice(int64_t ix, int64_t iy, uint32_t seed) {
  uint64_t h = static_cast<uint64_t>(ix) * 0x9E3779B97F4A7C15ull ^
               static_cast<uint64_t>(iy) * 0xC2B2AE3D27D4EB4Full ^ (uint64_t(seed) << 32);
  h ^= h >> 29;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 32;
  return static_cast<float>(h & 0xFFFFFF) * (2.0f / 16777215.0f) - 1.0f;
}

inline float smooth(float t) { return t * t * (3.0f - 2.0f * t); }

}  // namespace

float value_noise(double x, double y, uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  const float tx = smooth(static_cast<float>(x - fx)), ty = smooth(static_cast<float>(y - fy));
  const float a = lattice(ix, iy, seed), b = lattice(ix + 1, iy, seed);
  const float c = lattice(ix, iy + 1, seed), d = lattice(ix + 1, iy + 1, seed);
  return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

float fbm(double x, double y, double frequency, int octaves, double footprint, uint32_t seed) {
  float sum = 0.0f, amp = 0.5f;
  double f = frequency;
  for (int o = 0; o < octaves; ++o) {
    // Wavelength 1/f against the pixel footprint: full weight above 4 footprints,
    // nothing below 2 (a band-limited texture reprojects without aliasing).
    const double ratio = 1.0 / (f * std::max(footprint, 1e-9));
    const float w = static_cast<float>(std::clamp(ratio / 2.0 - 1.0, 0.0, 1.0));
    if (w <= 0.0f) break;
    sum += amp * w * value_noise(x * f, y * f, seed + 101u * o);
    amp *= 0.5f;
    f *= 2.0;
  }
  return sum * 1.6f;
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
