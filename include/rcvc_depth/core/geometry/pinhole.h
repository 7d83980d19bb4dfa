// The one pinhole camera model of the package: the renderer, the datasets and their
// calibration files, the nodelets' camera_info, the clouds, the evaluation and the bag
// extraction all use it. Pixel centres at integers.
#pragma once

namespace rcvc_depth {
namespace core {

struct PinholeIntrinsics {
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  bool valid() const { return width > 0 && height > 0 && fx > 0 && fy > 0; }
  // KITTI's normalised intrinsics (fx = 0.58 W, fy = 1.92 H, principal point at the centre).
  static PinholeIntrinsics kitti_like(int width, int height) {
    return {width, height, 0.58 * width, 1.92 * height, 0.5 * width, 0.5 * height};
  }
};

}  // namespace core
}  // namespace rcvc_depth
