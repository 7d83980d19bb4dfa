// A synthetic drive: a town, the ego car's trajectory through it at 10 Hz, the
// camera on the car and the photometric drift of its exposure.
#pragma once

#include <Eigen/Geometry>
#include <vector>

#include "rcvc_depth/core/synth/renderer.h"
#include "rcvc_depth/core/synth/scene.h"
#include "rcvc_depth/core/synth/sensor.h"

namespace rcvc_depth {
namespace core {
namespace synth {

struct SequenceConfig {
  uint64_t seed = 1;
  int width = 640;
  int height = 192;
  int frames = 100;
  double rate = 10.0;  // Hz
  double min_speed = 5.0, max_speed = 15.0;
  double camera_height = 1.65;
  double mount_pitch_deg = 0.0;  // the camera pitched down (+) or up (-) on the car
  double fx_ratio = 0.0;         // fx / width, square pixels; 0: KITTI's (0.58 W, 1.92 H)
  SensorConfig sensor;           // the camera's response (default: ideal)
  double pitch_roll_noise_deg = 0.5;
  bool exposure_drift = true;
  double exposure_amplitude = 0.12;  // relative, peak
  SceneConfig scene;                 // seed, length and ego timing are filled in
};

class Sequence {
 public:
  explicit Sequence(const SequenceConfig& config);

  int size() const { return static_cast<int>(times_.size()); }
  double time(int i) const { return times_.at(i); }
  double exposure(int i) const { return exposures_.at(i); }
  // base_link (x forward, y left, z up, on the ground under the camera) in the world.
  const Eigen::Isometry3d& base_pose(int i) const { return base_.at(i); }
  // Camera optical frame (x right, y down, z forward) in the world.
  Eigen::Isometry3d camera_pose(int i) const { return base_.at(i) * base_to_camera_; }
  const Eigen::Isometry3d& base_to_camera() const { return base_to_camera_; }
  double speed(int i) const { return speeds_.at(i); }

  const Scene& scene() const { return scene_; }
  const PinholeIntrinsics& camera() const { return camera_; }
  const SequenceConfig& config() const { return config_; }

  // Frame i as the drive's camera sees it (its sensor applied, noise drawn per frame).
  void render(int i, Renderer* renderer, RenderedFrame* out) const;

  // The optical frame `height` metres above base_link, looking along base x, pitched down
  // by `pitch_deg`.
  static Eigen::Isometry3d optical_mount(double height, double pitch_deg = 0.0);

 private:
  SequenceConfig config_;
  PinholeIntrinsics camera_;
  Scene scene_;
  Eigen::Isometry3d base_to_camera_;
  std::vector<double> times_, exposures_, speeds_;
  std::vector<Eigen::Isometry3d> base_;
};

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
