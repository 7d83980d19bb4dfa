#include "rcvc_depth/core/infer/area_resize.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <vector>

namespace rcvc_depth {
namespace core {

namespace {

// One axis of the area average: output index d reads inputs first[d] .. first[d] + count[d] - 1
// with the weights at offset[d] in `w`.
struct AxisTaps {
  std::vector<int> first, count, offset;
  std::vector<float> w;
};

// The area weights of shrinking `in` samples to `out` (in >= out): output d covers the input
// interval [d * r, d * r + r), r = in / out; each input pixel it overlaps weighs the length of
// the overlap over the cell's length. Slivers of at most 1e-3 of a pixel are dropped, as
// cv::resize's INTER_AREA drops them.
AxisTaps area_taps(int in, int out) {
  AxisTaps t;
  const double r = static_cast<double>(in) / out;
  t.first.resize(out);
  t.count.resize(out);
  t.offset.resize(out);
  for (int d = 0; d < out; ++d) {
    const double a = d * r;
    const double b = std::min(a + r, static_cast<double>(in));
    const double cell = b - a;
    t.offset[d] = static_cast<int>(t.w.size());
    t.first[d] = -1;
    for (int s = static_cast<int>(std::floor(a)); s < in && s < b; ++s) {
      const double overlap = std::min<double>(s + 1, b) - std::max<double>(s, a);
      const bool whole = overlap >= 1.0 - 1e-12;
      if (!whole && overlap <= 1e-3) continue;
      if (t.first[d] < 0) t.first[d] = s;
      t.w.push_back(static_cast<float>(overlap / cell));
    }
    t.count[d] = static_cast<int>(t.w.size()) - t.offset[d];
  }
  return t;
}

template <typename T>
void shrink(const cv::Mat& image, cv::Size size, double scale, const std::array<int, 3>& planes,
            float* out) {
  const int cn = image.channels();
  const int row_len = image.cols * cn;
  const AxisTaps ty = area_taps(image.rows, size.height);
  const AxisTaps tx = area_taps(image.cols, size.width);
  const size_t plane = static_cast<size_t>(size.area());
  cv::parallel_for_(cv::Range(0, size.height), [&](const cv::Range& rows) {
    std::vector<float> acc(row_len);
    for (int dy = rows.start; dy < rows.end; ++dy) {
      // Vertical first: the weighted sum of the input rows this output row covers, every
      // channel of the whole row (a contiguous, vectorisable loop over the camera's bytes).
      for (int k = 0; k < ty.count[dy]; ++k) {
        const T* src = image.ptr<T>(ty.first[dy] + k);
        const float wk = static_cast<float>(ty.w[ty.offset[dy] + k] * scale);
        float* a = acc.data();
        if (k == 0) {
          for (int i = 0; i < row_len; ++i) a[i] = wk * static_cast<float>(src[i]);
        } else {
          for (int i = 0; i < row_len; ++i) a[i] += wk * static_cast<float>(src[i]);
        }
      }
      // Then across: each output pixel of each plane from its input columns.
      for (int p = 0; p < 3; ++p) {
        const int c = planes[p];
        float* dst = out + p * plane + static_cast<size_t>(dy) * size.width;
        for (int dx = 0; dx < size.width; ++dx) {
          const float* wx = tx.w.data() + tx.offset[dx];
          const float* a = acc.data() + static_cast<size_t>(tx.first[dx]) * cn + c;
          float sum = 0.f;
          for (int k = 0; k < tx.count[dx]; ++k) sum += wx[k] * a[k * cn];
          dst[dx] = sum;
        }
      }
    }
  });
}

}  // namespace

bool area_shrink_applies(const cv::Mat& image, cv::Size size) {
  const int depth = image.depth(), cn = image.channels();
  return !image.empty() && (depth == CV_8U || depth == CV_16U || depth == CV_32F) &&
         (cn == 1 || cn == 3 || cn == 4) && size.width > 0 && size.height > 0 &&
         size.width <= image.cols && size.height <= image.rows;
}

void area_shrink_planar(const cv::Mat& image, cv::Size size, double scale,
                        const std::array<int, 3>& channel_of_plane, float* out) {
  if (!area_shrink_applies(image, size))
    throw std::invalid_argument(
        "area_shrink_planar: needs an 8U, 16U or 32F image of 1, 3 or 4 channels at least as "
        "large as the output on both axes");
  for (const int c : channel_of_plane) {
    if (c < 0 || c >= std::min(image.channels(), 3))
      throw std::invalid_argument("area_shrink_planar: channel index out of range");
  }
  switch (image.depth()) {
    case CV_8U:
      shrink<uint8_t>(image, size, scale, channel_of_plane, out);
      break;
    case CV_16U:
      shrink<uint16_t>(image, size, scale, channel_of_plane, out);
      break;
    default:
      shrink<float>(image, size, scale, channel_of_plane, out);
      break;
  }
}

}  // namespace core
}  // namespace rcvc_depth
