// Pillow's LANCZOS resize of 8-bit images, written from its documented algorithm
// (libImaging/Resample.c: separable convolution, fixed-point coefficients); the
// arithmetic below is what makes the bytes equal: double-precision kernel weights,
// normalised per output pixel, rounded half away from zero to 22 fractional bits, sums
// started at one half and clipped after an arithmetic shift.
#include "rcvc_depth/core/infer/pil_resize.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <opencv2/core/utility.hpp>
#include <stdexcept>
#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {

namespace {

// 8 bits of result, 2 bits of headroom for the kernel's negative lobes and overshoot.
constexpr int kPrecisionBits = 32 - 8 - 2;
constexpr double kLanczosSupport = 3.0;

double sinc(double x) {
  if (x == 0.0) return 1.0;
  x = x * M_PI;
  return std::sin(x) / x;
}

double lanczos(double x) {
  if (-kLanczosSupport <= x && x < kLanczosSupport) return sinc(x) * sinc(x / kLanczosSupport);
  return 0.0;
}

// One axis' resampling: output pixel i reads `count[i]` input pixels from `first[i]` on,
// with the fixed-point weights taps[i * ksize + 0 .. count[i]).
struct Axis {
  int ksize = 0;
  std::vector<int> first, count;
  std::vector<int32_t> taps;
};

Axis coefficients(int in_size, int out_size) {
  // Pillow's box is (0, 0, in_w, in_h) as floats: the scale is (in1 - in0) / out.
  const float in0 = 0.0f, in1 = static_cast<float>(in_size);
  const double scale = static_cast<double>(in1 - in0) / out_size;
  const double filterscale = scale < 1.0 ? 1.0 : scale;  // widen only when shrinking
  const double support = kLanczosSupport * filterscale;
  Axis a;
  a.ksize = static_cast<int>(std::ceil(support)) * 2 + 1;
  a.first.resize(out_size);
  a.count.resize(out_size);
  a.taps.assign(static_cast<size_t>(out_size) * a.ksize, 0);
  std::vector<double> w(a.ksize);
  const double ss = 1.0 / filterscale;
  for (int i = 0; i < out_size; ++i) {
    const double center = in0 + (i + 0.5) * scale;
    int lo = static_cast<int>(center - support + 0.5);  // truncation, as the C cast
    if (lo < 0) lo = 0;
    int hi = static_cast<int>(center + support + 0.5);
    if (hi > in_size) hi = in_size;
    const int n = hi - lo;
    double sum = 0.0;
    for (int x = 0; x < n; ++x) {
      w[x] = lanczos((x + lo - center + 0.5) * ss);
      sum += w[x];
    }
    int32_t* t = &a.taps[static_cast<size_t>(i) * a.ksize];
    for (int x = 0; x < n; ++x) {
      const double k = sum != 0.0 ? w[x] / sum : w[x];
      const double f = k * (1 << kPrecisionBits);
      t[x] = static_cast<int32_t>(k < 0 ? -0.5 + f : 0.5 + f);
    }
    a.first[i] = lo;
    a.count[i] = n;
  }
  return a;
}

inline uint8_t clip8(int32_t v) {
  // Pillow: (v >> PRECISION_BITS) clamped to 0..255, the shift rounding towards -inf.
  if (v < 0) return 0;
  v >>= kPrecisionBits;
  return static_cast<uint8_t>(v > 255 ? 255 : v);
}

// Rows [row0, row0 + dst.rows) of src resampled along x into dst (C channels).
template <int C>
void horizontal(const cv::Mat& src, int row0, const Axis& a, cv::Mat& dst) {
  cv::parallel_for_(cv::Range(0, dst.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const uint8_t* in = src.ptr<uint8_t>(row0 + y);
      uint8_t* out = dst.ptr<uint8_t>(y);
      for (int i = 0; i < dst.cols; ++i) {
        const int32_t* k = &a.taps[static_cast<size_t>(i) * a.ksize];
        const uint8_t* p = in + static_cast<size_t>(a.first[i]) * C;
        const int n = a.count[i];
        int32_t s[C];
        for (int c = 0; c < C; ++c) s[c] = 1 << (kPrecisionBits - 1);
        for (int x = 0; x < n; ++x) {
          for (int c = 0; c < C; ++c) s[c] += int32_t(p[x * C + c]) * k[x];
        }
        for (int c = 0; c < C; ++c) out[i * C + c] = clip8(s[c]);
      }
    }
  });
}

// src resampled along y into dst; output row i reads src rows first[i] - row_shift on.
void vertical(const cv::Mat& src, int row_shift, const Axis& a, cv::Mat& dst) {
  const int n_values = dst.cols * dst.channels();
  cv::parallel_for_(cv::Range(0, dst.rows), [&](const cv::Range& rows) {
    std::vector<int32_t> acc(n_values);
    for (int y = rows.start; y < rows.end; ++y) {
      const int32_t* k = &a.taps[static_cast<size_t>(y) * a.ksize];
      const int first = a.first[y] - row_shift;
      std::fill(acc.begin(), acc.end(), int32_t(1) << (kPrecisionBits - 1));
      for (int t = 0; t < a.count[y]; ++t) {  // integer sums: the order does not matter
        const uint8_t* in = src.ptr<uint8_t>(first + t);
        const int32_t w = k[t];
        int32_t* s = acc.data();
        for (int j = 0; j < n_values; ++j) s[j] += int32_t(in[j]) * w;
      }
      uint8_t* out = dst.ptr<uint8_t>(y);
      for (int j = 0; j < n_values; ++j) out[j] = clip8(acc[j]);
    }
  });
}

}  // namespace

cv::Mat pil_resize_lanczos(const cv::Mat& image, cv::Size size) {
  if (image.empty()) throw std::invalid_argument("pil_resize_lanczos: empty image");
  if (image.type() != CV_8UC1 && image.type() != CV_8UC3) {
    throw std::invalid_argument(
        "pil_resize_lanczos: need an 8-bit 1- or 3-channel image, got type " +
        cv::typeToString(image.type()));
  }
  if (size.width <= 0 || size.height <= 0) {
    throw std::invalid_argument("pil_resize_lanczos: bad output size " +
                                std::to_string(size.width) + "x" + std::to_string(size.height));
  }
  if (size == image.size()) return image.clone();  // Pillow: a copy
  const bool need_h = size.width != image.cols;
  const bool need_v = size.height != image.rows;
  const Axis ay = coefficients(image.rows, size.height);
  // The input rows the vertical pass reads (all of them when it does not run).
  const int row_first = ay.first.front();
  const int row_last = ay.first.back() + ay.count.back();
  cv::Mat cur = image;
  int shift = 0;
  if (need_h) {
    const Axis ax = coefficients(image.cols, size.width);
    cv::Mat tmp(row_last - row_first, size.width, image.type());
    if (image.channels() == 1) {
      horizontal<1>(image, row_first, ax, tmp);
    } else {
      horizontal<3>(image, row_first, ax, tmp);
    }
    cur = tmp;
    shift = row_first;
  }
  if (!need_v) return cur;
  cv::Mat out(size.height, cur.cols, image.type());
  vertical(cur, shift, ay, out);
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
