// A camera frame shrunk to the network's size in one pass: OpenCV's INTER_AREA
// weights (each output pixel the mean of the input pixels it covers, partial pixels by the
// share covered) applied straight to the 8-bit, 16-bit or float camera pixels, scaled to
// [0, 1] and written as the network's float planes. The values are those of converting the
// whole frame to float and resizing it with cv::resize(INTER_AREA), up to float rounding
// (the products are summed in another order), without the frame-sized float image between:
// at 1936x1216 that image alone is 28 MB written and read again. OpenCV only (no LibTorch).
#pragma once

#include <array>
#include <opencv2/core.hpp>

namespace rcvc_depth {
namespace core {

// True when area_shrink_planar applies: CV_8U, CV_16U or CV_32F with 1, 3 or 4 channels and
// `size` no larger than the image on either axis (cv::resize's INTER_AREA averages only then;
// enlarging an axis is not an area average).
bool area_shrink_applies(const cv::Mat& image, cv::Size size);

// `image` shrunk to `size` with INTER_AREA's weights, times `scale`: plane p of `out` (3
// planes of size.area() floats, row-major, one after the other) holds the image's channel
// `channel_of_plane[p]` (a grey image: {0, 0, 0}; BGR to RGB: {2, 1, 0}; a fourth channel is
// never read). Rows run in parallel (cv::parallel_for_). std::invalid_argument when
// !area_shrink_applies(image, size) or a channel index is out of range.
void area_shrink_planar(const cv::Mat& image, cv::Size size, double scale,
                        const std::array<int, 3>& channel_of_plane, float* out);

}  // namespace core
}  // namespace rcvc_depth
