#include "rcvc_depth/core/synth/sequence.h"

#include <cmath>

#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace synth {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A smooth random signal in [-1, 1]: two sines of random period and phase.
struct Wobble {
  double p1, p2, f1, f2;
  explicit Wobble(Rng& rng)
      : p1(rng.uniform(0, 2 * kPi)),
        p2(rng.uniform(0, 2 * kPi)),
        f1(rng.uniform(0.05, 0.2)),
        f2(rng.uniform(0.3, 0.9)) {}
  double operator()(double t) const {
    return 0.6 * std::sin(2 * kPi * f1 * t + p1) + 0.4 * std::sin(2 * kPi * f2 * t + p2);
  }
};

}  // namespace

Eigen::Isometry3d Sequence::optical_mount(double height, double pitch_deg) {
  Eigen::Matrix3d R;
  // Columns: the optical x (right), y (down), z (forward) axes in base_link.
  R << 0, 0, 1,  //
      -1, 0, 0,  //
      0, -1, 0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  // Pitched down: the optical z axis turns towards +y (down) about the optical x axis.
  T.linear() = R * Eigen::AngleAxisd(-pitch_deg * kPi / 180.0, Eigen::Vector3d::UnitX()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(0, 0, height);
  return T;
}

Sequence::Sequence(const SequenceConfig& config)
    : config_(config), camera_(PinholeIntrinsics::kitti_like(config.width, config.height)) {
  if (config.fx_ratio > 0) {
    const double f = config.fx_ratio * config.width;
    camera_ = {config.width, config.height, f, f, 0.5 * config.width, 0.5 * config.height};
  }
  Rng rng(config.seed * 7919 + 17);
  const double duration = config.frames / config.rate;
  const double mid = 0.5 * (config.min_speed + config.max_speed);
  const double amp = 0.5 * (config.max_speed - config.min_speed);
  const Wobble speed_wobble(rng), pitch_wobble(rng), roll_wobble(rng), lateral_wobble(rng),
      exposure_wobble(rng);

  SceneConfig sc = config.scene;
  sc.seed = config.seed;
  sc.ego_start = 60.0;
  sc.ego_speed = mid;
  sc.duration = duration;
  sc.length = sc.ego_start + config.max_speed * duration + 100.0;
  scene_ = make_town(sc);
  base_to_camera_ = optical_mount(config.camera_height, config.mount_pitch_deg);

  const double lane = -0.5 * scene_.road.lane_width;  // right-hand traffic, inner lane
  const double noise = config.pitch_roll_noise_deg * kPi / 180.0;
  double s = sc.ego_start;
  const double dt = 1.0 / config.rate;
  const int sub = 20;
  for (int i = 0; i < config.frames; ++i) {
    const double t = i * dt;
    const double v = mid + amp * speed_wobble(t);
    const double d = lane + 0.25 * lateral_wobble(t);
    const PathPoint p = scene_.path.at(s);
    // Heading follows the path, plus the slope of the lateral wobble.
    const double dd = 0.25 * (lateral_wobble(t + 0.05) - lateral_wobble(t - 0.05)) / 0.1;
    const double yaw = p.heading + std::atan2(dd, std::max(v, 0.1));
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(p.position.x(), p.position.y(), 0.0) +
                      d * Eigen::Vector3d(p.normal().x(), p.normal().y(), 0.0);
    T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(noise * pitch_wobble(t), Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(noise * roll_wobble(t), Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    base_.push_back(T);
    times_.push_back(t);
    speeds_.push_back(v);
    exposures_.push_back(
        config.exposure_drift ? 1.0 + config.exposure_amplitude * exposure_wobble(0.5 * t) : 1.0);
    for (int k = 0; k < sub; ++k) {
      s += (mid + amp * speed_wobble(t + (k + 0.5) * dt / sub)) * dt / sub;
    }
  }
}

void Sequence::render(int i, Renderer* renderer, RenderedFrame* out) const {
  renderer->render(scene_, camera_pose(i), time(i), exposure(i), out);
  apply_sensor(config_.sensor, config_.seed * 1000003ull + uint64_t(i), &out->rgb);
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
