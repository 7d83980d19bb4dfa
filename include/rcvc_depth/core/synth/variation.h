// How far the drives of a rendered town differ from the default KITTI-like camera in its
// default-looking town (rcvc_synth --vary): each kind of variation drawn per drive from
// the drive's seed, so the same seed renders the same bytes.
#pragma once

#include <string>

#include "rcvc_depth/core/synth/sequence.h"

namespace rcvc_depth {
namespace core {
namespace synth {

struct Variation {
  bool layout = false;      // lanes, lane / parking / sidewalk widths, setbacks, roadside clutter
  bool shadows = false;     // cast sun shadows, the sun 11-63 degrees up
  bool texture = false;     // texture contrast x1.3-2.5 and a fine detail layer
  bool camera = false;      // camera height 1.2-2.2 m, pitch -3..3 degrees
  bool intrinsics = false;  // fx / width 0.45-1.2 (log-uniform), square pixels
  bool sensor = false;  // blur, vignetting, exposure, white balance, gamma, gray (1 in 4), noise
  // Half the drives on a narrow residential street: one lane a side, walls, garages and
  // fences at the sidewalk's edge, vans and trailers parked (SceneConfig::narrow_street).
  bool narrow = false;
  bool any() const {
    return layout || shadows || texture || camera || intrinsics || sensor || narrow;
  }
  // "none", "all" or a comma-separated list of the names above; throws
  // std::invalid_argument naming an unknown one.
  static Variation parse(const std::string& list);
  std::string names() const;  // the list parse() reads back ("none" when empty)
};

// `base` with what `v` varies drawn from base.seed (the rest of `base` kept).
SequenceConfig vary(const SequenceConfig& base, const Variation& v);

// One line: the drive's camera (height, pitch, fx / width) and its sensor.
std::string describe_camera(const SequenceConfig& c);

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
