#include "rcvc_depth/core/synth/scene.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace synth {
namespace {

constexpr double kPi = 3.14159265358979323846;

Eigen::Vector2d rotate(const Eigen::Vector2d& v, double yaw) {
  const double c = std::cos(yaw), s = std::sin(yaw);
  return {c * v.x() - s * v.y(), s * v.x() + c * v.y()};
}

Primitive box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half, double yaw, Material m,
              const Eigen::Vector3f& albedo, uint32_t seed) {
  Primitive p;
  p.shape = Shape::kBox;
  p.centre = centre;
  p.half = half;
  p.yaw = yaw;
  p.material = m;
  p.albedo = albedo;
  p.texture_seed = seed;
  return p;
}

Eigen::Vector3f colour(Rng& rng, const std::vector<Eigen::Vector3f>& palette, double jitter) {
  Eigen::Vector3f c = palette[rng.integer(0, static_cast<int>(palette.size()) - 1)];
  for (int i = 0; i < 3; ++i)
    c[i] = std::clamp(c[i] * float(1.0 + jitter * rng.normal()), 0.02f, 0.98f);
  return c;
}

// A car in its own frame: body, glass cabin, four tyres.
std::vector<Primitive> car_parts(Rng& rng) {
  static const std::vector<Eigen::Vector3f> paints = {
      {0.75f, 0.08f, 0.06f}, {0.1f, 0.2f, 0.6f},  {0.85f, 0.85f, 0.85f}, {0.15f, 0.15f, 0.17f},
      {0.55f, 0.57f, 0.6f},  {0.2f, 0.45f, 0.2f}, {0.9f, 0.75f, 0.2f}};
  const double L = rng.uniform(3.9, 4.8), W = rng.uniform(1.7, 1.9);
  const uint32_t seed = static_cast<uint32_t>(rng.next());
  std::vector<Primitive> parts;
  parts.push_back(box({0, 0, 0.675}, {L / 2, W / 2, 0.375}, 0, Material::kCarBody,
                      colour(rng, paints, 0.05), seed));
  parts.push_back(box({-0.05 * L, 0, 1.27}, {0.28 * L, W / 2 - 0.08, 0.22}, 0, Material::kCarGlass,
                      {0.12f, 0.14f, 0.17f}, seed + 1));
  for (int sx : {-1, 1}) {
    for (int sy : {-1, 1}) {
      parts.push_back(box({sx * 0.33 * L, sy * (W / 2 - 0.12), 0.3}, {0.32, 0.13, 0.3}, 0,
                          Material::kTyre, {0.05f, 0.05f, 0.05f}, seed + 2));
    }
  }
  return parts;
}

bool near_any(double s, const std::vector<double>& marks, double r) {
  for (double m : marks) {
    if (std::abs(s - m) < r) return true;
  }
  return false;
}

// A van or a trailer in its own frame (parked in a narrow street): a tall box body on four
// tyres; a van with a glass band at its front, a trailer low and short.
std::vector<Primitive> van_parts(Rng& rng) {
  static const std::vector<Eigen::Vector3f> paints = {{0.85f, 0.85f, 0.85f},
                                                      {0.15f, 0.2f, 0.45f},
                                                      {0.55f, 0.57f, 0.6f},
                                                      {0.6f, 0.1f, 0.08f},
                                                      {0.2f, 0.22f, 0.25f}};
  const bool trailer = rng.chance(0.4);
  const double L = trailer ? rng.uniform(2.4, 3.6) : rng.uniform(4.8, 6.0);
  const double W = trailer ? rng.uniform(1.5, 2.0) : rng.uniform(1.9, 2.2);
  const double H = trailer ? rng.uniform(1.1, 1.7) : rng.uniform(1.9, 2.6);
  const double z0 = trailer ? 0.55 : 0.35;
  const uint32_t seed = static_cast<uint32_t>(rng.next());
  std::vector<Primitive> parts;
  parts.push_back(box({0, 0, z0 + H / 2}, {L / 2, W / 2, H / 2}, 0,
                      trailer ? Material::kMatte : Material::kCarBody, colour(rng, paints, 0.08),
                      seed));
  if (!trailer) {
    parts.push_back(box({0.42 * L, 0, z0 + 0.72 * H}, {0.09 * L, W / 2 + 0.01, 0.16 * H}, 0,
                        Material::kCarGlass, {0.12f, 0.14f, 0.17f}, seed + 1));
  }
  for (int sx : {-1, 1}) {
    for (int sy : {-1, 1}) {
      if (trailer && sx < 0) continue;  // one axle
      parts.push_back(box({trailer ? 0.0 : sx * 0.33 * L, sy * (W / 2 - 0.12), 0.3},
                          {0.32, 0.13, 0.3}, 0, Material::kTyre, {0.05f, 0.05f, 0.05f}, seed + 2));
    }
  }
  return parts;
}

// Roadside clutter of a varied town (rcvc_synth --vary layout) on one side of the road:
// low walls, fences and hedges along the sidewalk's outer edge, and bins, boxes and kiosks
// on the sidewalk, so that near objects stand at many distances from the road.
// `dense` (a narrow street): near-continuous walls, fences and hedges.
void add_clutter(Scene* scene, const std::vector<double>& crossings, int side, double total,
                 Rng* rng, bool dense = false) {
  const RoadLayout& road = scene->road;
  const double hw = road.half_width();
  static const std::vector<Eigen::Vector3f> tones = {{0.55f, 0.52f, 0.48f}, {0.3f, 0.28f, 0.26f},
                                                     {0.62f, 0.4f, 0.3f},   {0.2f, 0.35f, 0.18f},
                                                     {0.7f, 0.7f, 0.72f},   {0.15f, 0.25f, 0.4f}};
  for (double s = rng->uniform(0, 20); s < total;
       s += dense ? rng->uniform(0.5, 5.0) : rng->uniform(8, 30)) {
    const double len = dense ? rng->uniform(3.0, 18.0) : rng->uniform(0.6, 14.0);
    if (near_any(s + len / 2, crossings, len / 2 + 8)) continue;
    const PathPoint p = scene->path.at(s + len / 2);
    const bool line = len > 3.0;  // a wall, fence or hedge; otherwise a box-like object
    const double h = line ? rng->uniform(dense ? 1.0 : 0.5, 2.0) : rng->uniform(0.8, 2.6);
    const double thick = line ? rng->uniform(0.15, 0.8) : rng->uniform(0.5, 2.0);
    const double near = line ? hw + road.sidewalk_width
                             : hw + rng->uniform(0.5, std::max(0.6, road.sidewalk_width - 0.3));
    const Eigen::Vector2d c = p.position + side * (near + thick / 2) * p.normal();
    const bool leafy = line && rng->chance(0.3);
    scene->statics.push_back(
        box({c.x(), c.y(), road.curb_height + h / 2}, {len / 2, thick / 2, h / 2},
            p.heading + (line ? 0.0 : rng->uniform(-0.15, 0.15)),
            leafy ? Material::kFoliage : Material::kMatte,
            leafy ? Eigen::Vector3f(0.18f, 0.38f, 0.14f) : colour(*rng, tones, 0.1),
            static_cast<uint32_t>(rng->next())));
  }
}

}  // namespace

Eigen::Vector2d PathPoint::tangent() const { return {std::cos(heading), std::sin(heading)}; }
Eigen::Vector2d PathPoint::normal() const { return {-std::sin(heading), std::cos(heading)}; }

RoadPath::RoadPath(std::vector<PathPoint> samples, double spacing)
    : samples_(std::move(samples)), spacing_(spacing) {
  Eigen::Vector2d lo = samples_.front().position, hi = lo;
  for (const auto& p : samples_) {
    lo = lo.cwiseMin(p.position);
    hi = hi.cwiseMax(p.position);
  }
  lo -= Eigen::Vector2d::Constant(kMaxLateral + 1);
  hi += Eigen::Vector2d::Constant(kMaxLateral + 1);
  origin_ = lo;
  nx_ = static_cast<int>(std::ceil((hi.x() - lo.x()) / cell_)) + 1;
  ny_ = static_cast<int>(std::ceil((hi.y() - lo.y()) / cell_)) + 1;
  s_map_.assign(size_t(nx_) * ny_, 0.0f);
  d_map_.assign(size_t(nx_) * ny_, float(kMaxLateral));
  std::vector<float> along(size_t(nx_) * ny_, std::numeric_limits<float>::max());
  // Each cell takes the road coordinates relative to the sample whose normal line
  // passes closest to it: s = s_i + (c - p_i) . t_i, d = (c - p_i) . n_i.
  const double step = cell_ * 0.5;
  for (const auto& p : samples_) {
    const Eigen::Vector2d t = p.tangent(), n = p.normal();
    for (double d = -kMaxLateral; d <= kMaxLateral; d += step) {
      const Eigen::Vector2d q = p.position + d * n;
      const int cx = static_cast<int>(std::lround((q.x() - origin_.x()) / cell_));
      const int cy = static_cast<int>(std::lround((q.y() - origin_.y()) / cell_));
      for (int oy = -1; oy <= 1; ++oy) {
        for (int ox = -1; ox <= 1; ++ox) {
          const int ix = cx + ox, iy = cy + oy;
          if (ix < 0 || iy < 0 || ix >= nx_ || iy >= ny_) continue;
          const Eigen::Vector2d c = origin_ + cell_ * Eigen::Vector2d(ix, iy);
          const Eigen::Vector2d delta = c - p.position;
          const double a = std::abs(delta.dot(t)), dd = delta.dot(n);
          const size_t k = size_t(iy) * nx_ + ix;
          if (std::abs(dd) > kMaxLateral) continue;
          // Prefer the foot point nearest along the road; among equals the nearer |d|.
          const double key = a + 1e-3 * std::abs(dd);
          if (key < along[k]) {
            along[k] = float(key);
            s_map_[k] = float(p.s + delta.dot(t));
            d_map_[k] = float(dd);
          }
        }
      }
    }
  }
}

PathPoint RoadPath::at(double s) const {
  const double x = std::clamp(s / spacing_, 0.0, double(samples_.size() - 1));
  const size_t i = std::min(static_cast<size_t>(x), samples_.size() - 2);
  const double f = x - double(i);
  const PathPoint& a = samples_[i];
  const PathPoint& b = samples_[i + 1];
  PathPoint p;
  p.s = s;
  p.position = a.position + f * (b.position - a.position);
  double dh = b.heading - a.heading;
  p.heading = a.heading + f * dh;
  return p;
}

void RoadPath::road_coordinates(double x, double y, double* s, double* d) const {
  const double gx = (x - origin_.x()) / cell_, gy = (y - origin_.y()) / cell_;
  if (gx < 0 || gy < 0 || gx >= nx_ - 1 || gy >= ny_ - 1) {
    *s = 0.0;
    *d = kMaxLateral;
    return;
  }
  const int ix = static_cast<int>(gx), iy = static_cast<int>(gy);
  const double fx = gx - ix, fy = gy - iy;
  const size_t k = size_t(iy) * nx_ + ix;
  auto lerp2 = [&](const std::vector<float>& m) {
    const double a = m[k], b = m[k + 1], c = m[k + nx_], e = m[k + nx_ + 1];
    return (a + (b - a) * fx) * (1 - fy) + (c + (e - c) * fx) * fy;
  };
  *s = lerp2(s_map_);
  *d = lerp2(d_map_);
}

void Scene::primitives_at(double t, std::vector<Primitive>* out) const {
  out->assign(statics.begin(), statics.end());
  for (size_t o = 0; o < objects.size(); ++o) {
    const Object& obj = objects[o];
    Eigen::Vector2d pos;
    double yaw;
    if (obj.follows_road && !path.empty()) {
      const PathPoint p = path.at(obj.s0 + (obj.moving ? obj.speed * t : 0.0));
      pos = p.position + obj.d * p.normal();
      yaw = p.heading + (obj.speed < 0 ? kPi : 0.0);
    } else {
      pos = obj.origin + (obj.moving ? t : 0.0) * obj.velocity;
      yaw = obj.yaw;
    }
    for (Primitive part : obj.parts) {
      const Eigen::Vector2d xy = pos + rotate(part.centre.head<2>(), yaw);
      part.centre.x() = xy.x();
      part.centre.y() = xy.y();
      part.yaw += yaw;
      part.object = static_cast<int>(o);
      out->push_back(part);
    }
  }
}

Scene make_town(const SceneConfig& cfg) {
  Rng rng(cfg.seed);
  Scene scene;
  scene.ground_seed = static_cast<uint32_t>(rng.next());
  scene.shadow_strength = cfg.shadow_strength;
  const double az = rng.uniform(0, 2 * kPi);
  double el = rng.uniform(0.5, 1.1);
  const bool dusk = cfg.style == SceneStyle::kDusk;
  if (dusk) {
    el = 0.12 + (el - 0.5) * 0.3;  // the same draw, mapped to 7-17 degrees
    scene.light = Eigen::Vector3f(1.05f, 0.78f, 0.52f);
    scene.ambient = 0.3f;
    scene.shadow_strength = std::max(cfg.shadow_strength, 0.55);
  }
  // The variations draw from their own generator: the default town's draws stay as they were.
  Rng vr(cfg.seed * 0x2545F4914F6CDD1Dull + 0x5EEDull);
  if (cfg.cast_shadows) {
    scene.cast_shadows = true;
    el = vr.uniform(0.2, 1.1);  // 11-63 degrees: long shadows as well as short ones
    if (dusk) el = 0.12 + (el - 0.2) * 0.2;
  }
  if (cfg.rich_texture) {
    scene.texture_gain = static_cast<float>(vr.uniform(1.3, 2.5));
    scene.detail = static_cast<float>(vr.uniform(0.06, 0.18));
  }
  if (cfg.vary_layout) {
    RoadLayout& r = scene.road;
    r.lanes_per_side = vr.chance(0.6) ? 1 : 2;
    r.lane_width = vr.uniform(2.8, 3.7);
    r.parking_width = vr.chance(0.25) ? 0.0 : vr.uniform(1.8, 2.5);
    r.sidewalk_width = vr.uniform(1.5, 4.0);
    r.curb_height = vr.uniform(0.08, 0.18);
  }
  // A narrow street draws from its own generator too (the other variations' draws kept).
  Rng nr(cfg.seed * 0x9E3779B97F4A7C15ull + 0xA11Eull);
  const bool narrow = cfg.narrow_street;
  if (narrow) {
    RoadLayout& r = scene.road;
    r.lanes_per_side = 1;
    r.lane_width = nr.uniform(2.5, 3.1);
    r.parking_width = nr.chance(0.5) ? 0.0 : nr.uniform(1.8, 2.2);
    r.sidewalk_width = nr.uniform(0.6, 1.6);
    r.curb_height = nr.uniform(0.08, 0.16);
  }
  scene.sun =
      Eigen::Vector3d(std::cos(az) * std::cos(el), std::sin(az) * std::cos(el), std::sin(el));

  // Centreline: alternating straight and curved stretches.
  const double spacing = 0.25;
  std::vector<PathPoint> pts;
  PathPoint cur;
  pts.push_back(cur);
  bool straight = true;
  const double total = cfg.length + 150.0;
  while (cur.s < total) {
    const double len = straight ? rng.uniform(50, 140) : rng.uniform(30, 90);
    const double curvature =
        straight ? 0.0 : (rng.chance(0.5) ? 1.0 : -1.0) / rng.uniform(60.0, 200.0);
    for (double u = 0; u < len && cur.s < total; u += spacing) {
      cur.heading += curvature * spacing;
      cur.position += spacing * cur.tangent();
      cur.s += spacing;
      pts.push_back(cur);
    }
    straight = !straight || rng.chance(0.35);
  }
  scene.path = RoadPath(pts, spacing);
  const RoadLayout& road = scene.road;
  const double hw = road.half_width();

  // Cross streets, where crossing cars pass and buildings leave a gap.
  std::vector<double> crossings;
  for (double s = cfg.ego_start + rng.uniform(40, 90); s < total - 30; s += rng.uniform(90, 160)) {
    crossings.push_back(s);
  }

  static const std::vector<Eigen::Vector3f> walls = {{0.78f, 0.7f, 0.55f}, {0.62f, 0.3f, 0.22f},
                                                     {0.6f, 0.6f, 0.62f},  {0.85f, 0.82f, 0.75f},
                                                     {0.45f, 0.4f, 0.35f}, {0.7f, 0.55f, 0.45f}};
  // Dusk: bluish greys, white render and dark brick (as many colours: the same draws).
  static const std::vector<Eigen::Vector3f> dusk_walls = {
      {0.5f, 0.55f, 0.65f}, {0.35f, 0.2f, 0.18f}, {0.9f, 0.9f, 0.92f},
      {0.3f, 0.35f, 0.4f},  {0.6f, 0.65f, 0.7f},  {0.25f, 0.25f, 0.3f}};
  for (int side : {-1, 1}) {
    // Buildings.
    for (double s = -20; s < total - 10;) {
      const double w = rng.uniform(8, 22);
      if (near_any(s + w / 2, crossings, w / 2 + 8)) {
        s += 4;
        continue;
      }
      const double depth = rng.uniform(8, 15);
      double height = rng.uniform(6, 22);
      double setback = rng.uniform(0.5, 3.0);
      if (cfg.vary_layout) setback = vr.chance(0.3) ? vr.uniform(3.0, 9.0) : vr.uniform(0.0, 2.0);
      if (narrow) {
        setback = nr.chance(0.8) ? nr.uniform(0.0, 0.8) : nr.uniform(2.0, 6.0);
        if (nr.chance(0.33)) height = nr.uniform(2.4, 3.6);  // a garage
      }
      const PathPoint p = scene.path.at(s + w / 2);
      const double d = side * (hw + road.sidewalk_width + setback + depth / 2);
      const Eigen::Vector2d c = p.position + d * p.normal();
      const bool plain =
          rng.chance(dusk ? std::max(0.5, cfg.low_texture_fraction) : cfg.low_texture_fraction);
      scene.statics.push_back(box({c.x(), c.y(), height / 2}, {w / 2, depth / 2, height / 2},
                                  p.heading, plain ? Material::kPlainWall : Material::kFacade,
                                  colour(rng, dusk ? dusk_walls : walls, 0.08),
                                  static_cast<uint32_t>(rng.next())));
      s += w + (rng.chance(0.3) ? rng.uniform(2, 8) : rng.uniform(0, 1.5));
    }
    // Poles near the curb.
    for (double s = rng.uniform(0, 25); s < total; s += rng.uniform(20, 30)) {
      if (near_any(s, crossings, 8)) continue;
      const PathPoint p = scene.path.at(s);
      const Eigen::Vector2d c = p.position + side * (hw + 0.6) * p.normal();
      const double h = rng.uniform(6, 8);
      Primitive pole =
          box({c.x(), c.y(), h / 2}, {rng.uniform(0.08, 0.12), 0, h / 2}, 0, Material::kPole,
              {0.3f, 0.31f, 0.33f}, static_cast<uint32_t>(rng.next()));
      pole.shape = Shape::kCylinder;
      scene.statics.push_back(pole);
    }
    // Trees on the sidewalk's outer edge.
    for (double s = rng.uniform(0, 12); s < total; s += rng.uniform(10, 16)) {
      if (near_any(s, crossings, 9) || !rng.chance(0.6) || narrow) continue;
      const PathPoint p = scene.path.at(s);
      const double r = rng.uniform(1.4, 2.2);
      // (A varied town's narrow sidewalk: the crown kept off the roadway.)
      const double at = cfg.vary_layout ? std::max(road.sidewalk_width - 0.8, r + 0.05)
                                        : road.sidewalk_width - 0.8;
      const Eigen::Vector2d c = p.position + side * (hw + at) * p.normal();
      const uint32_t seed = static_cast<uint32_t>(rng.next());
      Primitive trunk = box({c.x(), c.y(), 1.6}, {rng.uniform(0.15, 0.25), 0, 1.6}, 0,
                            Material::kTrunk, {0.35f, 0.25f, 0.15f}, seed);
      trunk.shape = Shape::kCylinder;
      Primitive crown = box({c.x(), c.y(), 3.0 + 0.6 * r}, {r, r, r}, 0, Material::kFoliage,
                            {0.2f, 0.42f, 0.15f}, seed + 7);
      crown.shape = Shape::kSphere;
      scene.statics.push_back(trunk);
      scene.statics.push_back(crown);
    }
    // Parked cars in the parking strip, facing that side's direction of travel.
    for (double s = rng.uniform(0, 6); s < total; s += rng.uniform(6.0, 7.5)) {
      if (near_any(s, crossings, 10) || !rng.chance(0.45) || road.parking_width <= 0) continue;
      Object car;
      car.parts = car_parts(rng);
      if (narrow && nr.chance(0.33)) car.parts = van_parts(nr);
      car.s0 = s;
      car.d = side * (hw - road.parking_width / 2);
      car.speed = side > 0 ? -1.0 : 1.0;  // only the sign (orientation) is used
      scene.objects.push_back(car);
    }
    if (cfg.vary_layout) add_clutter(&scene, crossings, side, total, &vr);
    if (narrow) add_clutter(&scene, crossings, side, total, &nr, true);
  }

  // Moving cars. Oncoming on the left lanes, same direction on the outer right lane (on a
  // street of one lane a side: the ego car's, faster than it, so they pull away).
  const int lanes = road.lanes_per_side;
  const double s_end = cfg.ego_start + cfg.ego_speed * cfg.duration;
  for (int i = 0; i < cfg.oncoming_cars; ++i) {
    Object car;
    car.parts = car_parts(rng);
    car.moving = true;
    car.speed = -rng.uniform(6, 14);
    car.d = (rng.chance(0.5) || lanes == 1 ? 0.5 : 1.5) * road.lane_width;
    car.s0 = rng.uniform(cfg.ego_start + 20, s_end + 150);
    scene.objects.push_back(car);
  }
  for (int i = 0; i < cfg.same_direction_cars; ++i) {
    Object car;
    car.parts = car_parts(rng);
    car.moving = true;
    car.speed = rng.uniform(7, 16);
    if (lanes == 1) car.speed = 17.0 + 0.4 * car.speed;
    car.d = -(lanes - 0.5) * road.lane_width;
    car.s0 = cfg.ego_start + rng.uniform(8, 90);
    scene.objects.push_back(car);
  }
  // Crossing cars pass the cross street a little before the ego car arrives there.
  for (int i = 0; i < cfg.crossing_cars && !crossings.empty(); ++i) {
    const double sc = crossings[i % crossings.size()] + rng.uniform(-2, 2);
    const double arrive = (sc - cfg.ego_start) / cfg.ego_speed;
    const double when = std::max(0.5, arrive - rng.uniform(1.5, 3.5));
    const PathPoint p = scene.path.at(sc);
    const double dir = rng.chance(0.5) ? 1.0 : -1.0;
    Object car;
    car.parts = car_parts(rng);
    car.moving = true;
    car.follows_road = false;
    car.velocity = dir * rng.uniform(5, 9) * p.normal();
    car.origin = p.position - when * car.velocity;
    car.yaw = std::atan2(car.velocity.y(), car.velocity.x());
    scene.objects.push_back(car);
  }
  return scene;
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
