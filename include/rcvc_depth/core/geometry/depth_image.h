// Depth-image geometry for outputs: intrinsics after crop + resize, range masking,
// back-projection to an organized XYZ grid and a colour view of inverse depth.
// Plain OpenCV; the ROS layer wraps these into camera_info, PointCloud2 and images.
#pragma once

#include <opencv2/core.hpp>

#include "rcvc_depth/core/geometry/pinhole.h"

namespace rcvc_depth {
namespace core {

// Intrinsics of the image obtained by cropping `crop` out of an image with intrinsics
// `in` and resizing the crop to out_width x out_height. Follows cv::resize and
// interpolate(align_corners = false), which map pixel centres as
// u' = (u - x0 + 0.5) * sx - 0.5, so cx' = (cx - x0 + 0.5) * sx - 0.5 and fx' = fx * sx.
// An empty crop means the whole image.
PinholeIntrinsics crop_and_resize(const PinholeIntrinsics& in, const cv::Rect& crop, int out_width,
                                  int out_height);

// Sets to NaN every value of a CV_32FC1 depth image that is not finite, <= 0, below
// min_depth or above max_depth (a bound <= 0 disables it). Never clamps.
void invalidate_out_of_range(cv::Mat& depth, double min_depth, double max_depth);

// Sets to NaN every valid value of a CV_32FC1 depth image whose depth differs from one of its
// four neighbours' by more than `threshold` times the nearer of the two: both sides of a
// depth discontinuity, where monocular depth smears "flying" points between an object and
// what is behind it (the cloud's edge filter). threshold <= 0: nothing changes.
void invalidate_depth_edges(cv::Mat& depth, double threshold);

// Organized back-projection of a CV_32FC1 depth image (metres along the optical axis)
// through K: a CV_32FC3 grid of (x, y, z) in the camera optical frame. Row i, column j
// comes from pixel (u, v) = (j * decimation, i * decimation); NaN where the depth is
// invalid or outside [min_depth, max_depth] (bounds <= 0 disabled).
cv::Mat backproject(const cv::Mat& depth, const PinholeIntrinsics& K, int decimation = 1,
                    double min_depth = 0.0, double max_depth = 0.0);

// Output size of `backproject` along an axis of `size` pixels.
inline int decimated_size(int size, int decimation) {
  return decimation <= 1 ? size : (size + decimation - 1) / decimation;
}

// A bgr8 view of inverse depth (near = warm, far = cool, invalid = black). With
// `automatic`, the range is the 2nd..98th percentile of the valid depths of this image;
// otherwise [min_depth, max_depth].
cv::Mat colorize_inverse_depth(const cv::Mat& depth, double min_depth, double max_depth,
                               bool automatic);

}  // namespace core
}  // namespace rcvc_depth
