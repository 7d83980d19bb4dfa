// Ray caster for synthetic scenes: RGB, exact depth along the optical axis and a
// mask of moving objects, one ray per pixel through the pixel centre.
#pragma once

#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <vector>

#include "rcvc_depth/core/geometry/pinhole.h"
#include "rcvc_depth/core/synth/scene.h"

namespace rcvc_depth {
namespace core {
namespace synth {

struct RenderedFrame {
  cv::Mat rgb;     // CV_8UC3, RGB order
  cv::Mat depth;   // CV_32FC1, metres along the optical axis, 0 = no value (sky)
  cv::Mat moving;  // CV_8UC1, 255 where the pixel shows a moving object
};

// The solids of one frame binned on a ground grid, for shadow rays towards the sun: a ray
// visits the cells under it (2D DDA) until it rises above the tallest solid.
class ShadowGrid {
 public:
  void build(const std::vector<Primitive>& prims);
  // Whether the ray from `point` towards `sun` (unit, z > 0) meets any solid.
  bool occluded(const std::vector<Primitive>& prims, const Eigen::Vector3d& point,
                const Eigen::Vector3d& sun);

 private:
  static constexpr double kCell = 4.0;  // metres
  Eigen::Vector2d origin_ = Eigen::Vector2d::Zero();
  int nx_ = 0, ny_ = 0;
  double top_ = 0.0;  // highest point of any solid
  std::vector<int> start_, items_;  // cell k holds items_[start_[k] .. start_[k + 1])
  std::vector<uint32_t> stamp_;     // per primitive: the last query that tested it
  uint32_t query_ = 0;
};

class Renderer {
 public:
  explicit Renderer(const PinholeIntrinsics& camera);

  // T_world_cam maps the camera optical frame (x right, y down, z forward) to the
  // world; `time` places moving objects; `exposure` scales every radiance.
  void render(const Scene& scene, const Eigen::Isometry3d& T_world_cam, double time,
              double exposure, RenderedFrame* out);

  const PinholeIntrinsics& camera() const { return camera_; }

 private:
  PinholeIntrinsics camera_;
  std::vector<Primitive> prims_;
  std::vector<Eigen::Vector3d> dirs_;  // world ray per pixel, camera-z component 1
  std::vector<double> t_;
  std::vector<int> hit_;  // primitive index, or a negative ground kind
  std::vector<int8_t> face_;
  ShadowGrid shadows_;
};

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
