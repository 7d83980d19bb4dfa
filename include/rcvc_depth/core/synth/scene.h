// A procedural driving scene: a road along a curved path (lanes, sidewalks, curbs),
// buildings, poles, trees, parked and moving cars. World frame: x, y on the ground,
// z up (REP 103), metres. All geometry is analytic so ray-cast depth is exact.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace rcvc_depth {
namespace core {
namespace synth {

enum class Material : uint8_t {
  kFacade,     // textured wall with a window grid
  kPlainWall,  // low-texture wall (a hard case for photometric losses)
  kRoof,
  kPole,
  kTrunk,
  kFoliage,
  kCarBody,
  kCarGlass,
  kTyre,
  kMatte,  // plain textured surface (tests)
};

enum class Shape : uint8_t { kBox, kCylinder, kSphere };

// One analytic solid. Box: centre, yaw about z, half extents. Cylinder: vertical,
// axis through centre.xy, radius = half.x, z from centre.z - half.z to centre.z +
// half.z (no caps: every cylinder is taller than the camera). Sphere: radius half.x.
struct Primitive {
  Shape shape = Shape::kBox;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  double yaw = 0.0;
  Eigen::Vector3d half = Eigen::Vector3d::Ones();
  Material material = Material::kMatte;
  Eigen::Vector3f albedo = Eigen::Vector3f::Constant(0.5f);
  uint32_t texture_seed = 0;
  int object = -1;  // index into Scene::objects
};

// A car or anything else that may move: its primitives are given in the object's
// frame (x forward, y left) and placed at the object's pose at time t.
struct Object {
  std::vector<Primitive> parts;
  bool moving = false;
  // Along the road: s(t) = s0 + speed * t at lateral offset d (speed < 0: oncoming).
  bool follows_road = true;
  double s0 = 0.0, d = 0.0, speed = 0.0;
  // Otherwise a straight line: position(t) = origin + velocity * t, fixed yaw.
  Eigen::Vector2d origin = Eigen::Vector2d::Zero(), velocity = Eigen::Vector2d::Zero();
  double yaw = 0.0;
};

struct PathPoint {
  double s = 0.0;
  Eigen::Vector2d position = Eigen::Vector2d::Zero();
  double heading = 0.0;  // radians, world x towards y
  Eigen::Vector2d tangent() const;
  Eigen::Vector2d normal() const;  // left of the tangent
};

// The road centreline sampled every `spacing` metres, with a raster of the road
// coordinates (s along, d left of the centreline) for any ground point.
class RoadPath {
 public:
  RoadPath() = default;
  RoadPath(std::vector<PathPoint> samples, double spacing);

  PathPoint at(double s) const;  // interpolated; clamped to the ends
  // Road coordinates of a ground point (bilinear in a 0.5 m raster; exact on
  // straight stretches). Points farther than kMaxLateral get |d| = kMaxLateral.
  void road_coordinates(double x, double y, double* s, double* d) const;
  double length() const { return samples_.empty() ? 0.0 : samples_.back().s; }
  bool empty() const { return samples_.empty(); }

  static constexpr double kMaxLateral = 60.0;

 private:
  std::vector<PathPoint> samples_;
  double spacing_ = 1.0;
  // Raster of (s, d).
  Eigen::Vector2d origin_ = Eigen::Vector2d::Zero();
  double cell_ = 0.5;
  int nx_ = 0, ny_ = 0;
  std::vector<float> s_map_, d_map_;
};

struct RoadLayout {
  double lane_width = 3.5;
  int lanes_per_side = 2;
  double parking_width = 2.0;
  double sidewalk_width = 3.0;
  double curb_height = 0.15;
  double half_width() const { return lanes_per_side * lane_width + parking_width; }
};

struct Scene {
  RoadPath path;  // empty: no road, an infinite ground plane at z = 0 (tests)
  RoadLayout road;
  bool has_ground = true;
  std::vector<Primitive> statics;                                       // in the world frame
  std::vector<Object> objects;                                          // cars (parked and moving)
  Eigen::Vector3d sun = Eigen::Vector3d(0.4, -0.3, 0.85).normalized();  // towards the sun
  uint32_t ground_seed = 1;
  double shadow_strength = 0.35;                    // darkening of ground shadow patches, 0 = none
  Eigen::Vector3f light = Eigen::Vector3f::Ones();  // colour of the light (RGB gains)
  float ambient = 0.45f;      // share of the radiance a surface turned away from the sun keeps
  bool cast_shadows = false;  // solids shadow what lies behind them from the sun
  float texture_gain = 1.0f;  // contrast of the surfaces' multi-scale texture
  float detail = 0.0f;  // amplitude of a fine (centimetre-scale) detail layer on every surface

  // Every primitive of the scene at time t in the world frame (statics first).
  void primitives_at(double t, std::vector<Primitive>* out) const;
};

// The look of a town. kDusk: a low, warm sun (long light, orange cast, darker shade),
// other wall colours, more plain walls and stronger shadows: the same geometry
// generator, a different appearance (for adaptation to a new domain).
enum class SceneStyle { kDay, kDusk };

struct SceneConfig {
  uint64_t seed = 1;
  SceneStyle style = SceneStyle::kDay;
  double length = 400.0;  // metres of road to build
  int oncoming_cars = 8;
  int same_direction_cars = 4;
  int crossing_cars = 3;
  double low_texture_fraction = 0.25;  // share of plain, low-texture walls
  double shadow_strength = 0.35;       // darker ground patches, 0 = off
  // Where and how the ego car will drive, so crossing cars cross in view.
  double ego_start = 60.0;  // s at t = 0
  double ego_speed = 10.0;  // mean, m/s
  double duration = 20.0;   // seconds
  // Variation (rcvc_synth --vary), each drawn from the seed and off by default, so that a
  // default town is the same as without them.
  bool vary_layout = false;   // lanes, lane / parking / sidewalk widths, setbacks, roadside clutter
  bool cast_shadows = false;  // solids cast the sun's shadows; the sun 11-63 degrees up
  bool rich_texture = false;  // stronger and finer multi-scale surface detail
  // A narrow residential street (rcvc_synth --vary narrow, half the drives): one lane a side
  // of 2.5-3.1 m, parking on both sides or none, a sidewalk of 0.6-1.6 m, most buildings at
  // its edge (a third of them garages 2.4-3.6 m high), near-continuous walls, fences and
  // hedges along it, a third of the parked vehicles vans or trailers; no sidewalk trees.
  bool narrow_street = false;
};

// Builds a random town along a random path of straight and curved stretches.
Scene make_town(const SceneConfig& config);

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
