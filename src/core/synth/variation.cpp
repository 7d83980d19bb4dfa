#include "rcvc_depth/core/synth/variation.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace synth {

Variation Variation::parse(const std::string& list) {
  Variation v;
  if (list.empty() || list == "none") return v;
  if (list == "all") {
    v.layout = v.shadows = v.texture = v.camera = v.intrinsics = v.sensor = v.narrow = true;
    return v;
  }
  std::stringstream in(list);
  std::string name;
  while (std::getline(in, name, ',')) {
    if (name == "layout")
      v.layout = true;
    else if (name == "shadows")
      v.shadows = true;
    else if (name == "texture")
      v.texture = true;
    else if (name == "camera")
      v.camera = true;
    else if (name == "intrinsics")
      v.intrinsics = true;
    else if (name == "sensor")
      v.sensor = true;
    else if (name == "narrow")
      v.narrow = true;
    else
      throw std::invalid_argument(
          "unknown variation '" + name +
          "' (layout, shadows, texture, camera, intrinsics, sensor, narrow, "
          "all or none)");
  }
  return v;
}

std::string Variation::names() const {
  std::string s;
  auto add = [&](bool on, const char* name) {
    if (on) s += (s.empty() ? "" : ",") + std::string(name);
  };
  add(layout, "layout");
  add(shadows, "shadows");
  add(texture, "texture");
  add(camera, "camera");
  add(intrinsics, "intrinsics");
  add(sensor, "sensor");
  add(narrow, "narrow");
  return s.empty() ? "none" : s;
}

SequenceConfig vary(const SequenceConfig& base, const Variation& v) {
  SequenceConfig c = base;
  c.scene.vary_layout = v.layout;
  c.scene.cast_shadows = v.shadows;
  c.scene.rich_texture = v.texture;
  // Each kind from its own stream, so that turning one on does not move another's draws.
  if (v.camera) {
    Rng rng(base.seed * 31 + 1);
    c.camera_height = rng.uniform(1.2, 2.2);
    c.mount_pitch_deg = rng.uniform(-3.0, 3.0);
  }
  if (v.intrinsics) {
    Rng rng(base.seed * 31 + 2);
    c.fx_ratio = std::exp(rng.uniform(std::log(0.45), std::log(1.2)));
  }
  if (v.narrow) {
    Rng rng(base.seed * 31 + 4);
    c.scene.narrow_street = rng.chance(0.5);
  }
  if (v.sensor) {
    Rng rng(base.seed * 31 + 3);
    SensorConfig& s = c.sensor;
    s.blur = rng.chance(0.5) ? rng.uniform(0.3, 1.0) : 0.0;
    s.vignetting = rng.uniform(0.0, 0.35);
    s.exposure = std::exp(rng.uniform(std::log(0.8), std::log(1.6)));
    s.white_balance =
        Eigen::Vector3f(float(rng.uniform(0.88, 1.12)), 1.0f, float(rng.uniform(0.88, 1.12)));
    s.gamma = rng.uniform(0.8, 1.25);
    s.gray = rng.chance(0.25);
    s.noise = rng.uniform(0.003, 0.02);
  }
  return c;
}

std::string describe_camera(const SequenceConfig& c) {
  char line[160];
  const double fx_ratio = c.fx_ratio > 0 ? c.fx_ratio : 0.58;
  std::snprintf(line, sizeof(line), "camera %.2f m high, pitched %.2f deg down, fx / width %.3f; ",
                c.camera_height, c.mount_pitch_deg, fx_ratio);
  return (c.scene.narrow_street ? std::string("narrow street; ") : std::string()) + line +
         c.sensor.describe();
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
