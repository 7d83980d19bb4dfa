// Pillow's LANCZOS resize of 8-bit images, byte for byte: what Monodepth2's test_simple
// does to an image before its network sees it (PIL `Image.resize((w, h), Image.LANCZOS)`).
// OpenCV only (no LibTorch).
#pragma once

#include <opencv2/core.hpp>

namespace rcvc_depth {
namespace core {

// `image` (CV_8UC1 or CV_8UC3, any size, continuous or not) resized to `size` with the same
// bytes as Pillow's (9.x) Image.resize(size, Image.LANCZOS) of that image (mode "L" or
// "RGB"; the channels are independent, so BGR order gives the same bytes per channel).
//
// Pillow's separable convolution resampling: per axis, a Lanczos-3 kernel
// sinc(x) sinc(x / 3) on |x| < 3, its support widened by the downscale factor (none when
// enlarging), centred on each output pixel's centre in input coordinates, its taps
// normalised to sum 1 per output pixel and turned into 22-bit fixed point; each output
// value is the rounded fixed-point sum clipped to 0..255. Horizontal pass first (only the
// rows the vertical pass reads) into an 8-bit intermediate, then the vertical pass; an
// axis whose size does not change is not resampled, and an unchanged size is a copy.
// Rows run in parallel (cv::parallel_for_). std::invalid_argument for an empty image, a
// type other than 8UC1 / 8UC3 or a size that is not positive.
cv::Mat pil_resize_lanczos(const cv::Mat& image, cv::Size size);

}  // namespace core
}  // namespace rcvc_depth
