// The renderer's variations (rcvc_synth --vary): cast shadows by the geometry of the sun,
// varied street layouts that keep the road clear, a pitched camera's horizon, the drawn
// cameras and their calibration files, and the sensor model by value.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>

#include "rcvc_depth/core/synth/sensor.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/synth/variation.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
using namespace rcvc_depth::core::synth;
namespace fs = std::filesystem;

namespace {

Primitive make_box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half) {
  Primitive p;
  p.centre = centre;
  p.half = half;
  return p;
}

}  // namespace

// A box x in [10, 12], y in [-1, 2], z in [0, 2] on a flat ground, the sun 45 degrees up
// behind it (towards +x): the ground x in (8, 10), y in (-1, 2) is in its shadow. There
// the direct light is gone: brightness ambient / (ambient + (1 - ambient) sin 45) of the
// unshadowed render; everywhere else the two renders are the same bytes, depth too.
TEST(SynthShadows, BoxShadowsExactlyTheGroundTheSunCannotSee) {
  Scene scene;
  scene.statics.push_back(make_box({11.0, 0.5, 1.0}, {1.0, 1.5, 1.0}));
  scene.sun = Eigen::Vector3d(1.0, 0.0, 1.0).normalized();
  scene.shadow_strength = 0.0;
  const PinholeIntrinsics cam = PinholeIntrinsics::kitti_like(640, 192);
  Renderer r(cam);
  RenderedFrame lit, shadowed;
  r.render(scene, Sequence::optical_mount(1.65), 0.0, 1.0, &lit);
  scene.cast_shadows = true;
  r.render(scene, Sequence::optical_mount(1.65), 0.0, 1.0, &shadowed);
  EXPECT_EQ(cv::norm(lit.depth, shadowed.depth, cv::NORM_INF), 0.0);

  const double ratio = scene.ambient / (scene.ambient + (1.0 - scene.ambient) * std::sqrt(0.5));
  int inside = 0, outside = 0;
  double worst_inside = 0, worst_outside = 0;
  for (int v = int(cam.cy) + 1; v < cam.height; ++v) {
    for (int u = 0; u < cam.width; ++u) {
      const double d = lit.depth.at<float>(v, u);
      // The camera ray's ground point: x forward (depth), y left.
      const double gx = d, gy = -(u - cam.cx) / cam.fx * d;
      if (std::abs(d - 1.65 * cam.fy / (v - cam.cy)) > 1e-3 * d) continue;  // not ground
      const cv::Vec3b a = lit.rgb.at<cv::Vec3b>(v, u), b = shadowed.rgb.at<cv::Vec3b>(v, u);
      const bool in = gx > 8.05 && gx < 9.95 && gy > -0.95 && gy < 1.95;
      const bool out = gx < 7.9 || gy < -1.1 || gy > 2.1;
      for (int k = 0; k < 3; ++k) {
        if (in) worst_inside = std::max(worst_inside, std::abs(b[k] - ratio * a[k]));
        if (out) worst_outside = std::max(worst_outside, std::abs(double(b[k]) - a[k]));
      }
      inside += in;
      outside += out;
    }
  }
  EXPECT_GT(inside, 1000);
  EXPECT_GT(outside, 20000);
  EXPECT_LE(worst_inside, 1.0);  // 8-bit rounding of both renders
  EXPECT_EQ(worst_outside, 0.0);
}

// Without cast shadows the renderer is what it was: shadows off is the same bytes as a
// scene that never heard of them, and the box's own sunlit face is not self-shadowed.
TEST(SynthShadows, SunlitFaceIsNotShadowedByItsOwnSolid) {
  Scene scene;
  scene.has_ground = false;
  scene.statics.push_back(make_box({21.0, 0.0, 1.65}, {1.0, 3.0, 3.0}));  // face at x = 20
  scene.sun = Eigen::Vector3d(-1.0, 0.3, 0.6).normalized();  // lights the face the camera sees
  Renderer r(PinholeIntrinsics::kitti_like(320, 96));
  RenderedFrame a, b;
  r.render(scene, Sequence::optical_mount(1.65), 0.0, 1.0, &a);
  scene.cast_shadows = true;
  r.render(scene, Sequence::optical_mount(1.65), 0.0, 1.0, &b);
  EXPECT_GT(cv::countNonZero(a.depth), 1000);
  EXPECT_EQ(cv::norm(a.rgb, b.rgb, cv::NORM_INF), 0.0);
}

// Turning one variation on does not move another's draws: the shadows' and textures'
// towns have the default town's geometry, the varied layout's town the default sun.
TEST(SynthVariation, EachVariationDrawsFromItsOwnStream) {
  SceneConfig base;
  base.seed = 5;
  const Scene plain = make_town(base);
  SceneConfig look = base;
  look.cast_shadows = look.rich_texture = true;
  const Scene styled = make_town(look);
  ASSERT_EQ(styled.statics.size(), plain.statics.size());
  for (size_t i = 0; i < plain.statics.size(); ++i)
    EXPECT_EQ((styled.statics[i].centre - plain.statics[i].centre).norm(), 0.0) << i;
  EXPECT_GT(styled.texture_gain, 1.29f);
  EXPECT_GT(styled.detail, 0.05f);
  EXPECT_EQ(plain.texture_gain, 1.0f);
  EXPECT_EQ(plain.detail, 0.0f);
  SceneConfig layout = base;
  layout.vary_layout = true;
  EXPECT_EQ((make_town(layout).sun - plain.sun).norm(), 0.0);
}

// How far a solid reaches from its centre across the road (along: false) or along it, for a
// road heading `heading` (a box by its yaw; a cylinder or sphere by its radius).
static double half_extent(const Primitive& p, double heading, bool along) {
  if (p.shape != Shape::kBox) return p.half.x();
  const double a = p.yaw - heading;
  return along ? std::abs(p.half.x() * std::cos(a)) + std::abs(p.half.y() * std::sin(a))
               : std::abs(p.half.x() * std::sin(a)) + std::abs(p.half.y() * std::cos(a));
}

// Thirty varied towns: streets of one and two lanes a side, from about 3 m to 9 m to the
// curb; every building, wall, box, pole and tree off the roadway.
TEST(SynthVariation, VariedLayoutsSpanNarrowAndWideStreetsAndKeepTheRoadClear) {
  std::set<int> lanes;
  double narrowest = 1e9, widest = 0;
  for (uint64_t seed = 1; seed <= 30; ++seed) {
    SceneConfig c;
    c.seed = seed;
    c.length = 200;
    c.vary_layout = true;
    const Scene town = make_town(c);
    const double hw = town.road.half_width();
    lanes.insert(town.road.lanes_per_side);
    narrowest = std::min(narrowest, hw);
    widest = std::max(widest, hw);
    for (const Primitive& p : town.statics) {
      double s, d;
      town.path.road_coordinates(p.centre.x(), p.centre.y(), &s, &d);
      if (s < 5 || s > town.path.length() - 5) continue;  // the path's ends
      const double reach = half_extent(p, town.path.at(s).heading, false);
      EXPECT_GE(std::abs(d) - reach, hw - 0.05) << "seed " << seed << " at s " << s << ": shape "
                                                << int(p.shape) << " material " << int(p.material);
    }
  }
  EXPECT_EQ(lanes, (std::set<int>{1, 2}));
  EXPECT_LT(narrowest, 4.0);
  EXPECT_GT(widest, 8.5);
}

// Thirty narrow streets (--vary narrow): one lane a side, at most 5.3 m to the curb, every
// solid off the roadway; walls and fences line the street (along most of it something
// stands within 2.5 m of the curb on each side), vans or trailers among the parked
// vehicles; half of the drives of a town draw one.
TEST(SynthVariation, NarrowStreetsHaveNearWallsAndTallParkedVehicles) {
  int tall = 0, parked = 0;
  double lined = 0, samples = 0;
  for (uint64_t seed = 1; seed <= 30; ++seed) {
    SceneConfig c;
    c.seed = seed;
    c.length = 200;
    c.vary_layout = true;
    c.narrow_street = true;
    const Scene town = make_town(c);
    const double hw = town.road.half_width();
    EXPECT_EQ(town.road.lanes_per_side, 1);
    EXPECT_LE(hw, 5.3);
    // Per side, 1 m slices of road: is a solid's near face within 2.5 m of the curb?
    std::map<std::pair<int, int>, bool> near;
    for (const Primitive& p : town.statics) {
      double s, d;
      town.path.road_coordinates(p.centre.x(), p.centre.y(), &s, &d);
      if (s < 5 || s > town.path.length() - 5) continue;
      const double reach = half_extent(p, town.path.at(s).heading, false);
      const double along = half_extent(p, town.path.at(s).heading, true);
      EXPECT_GE(std::abs(d) - reach, hw - 0.05) << "seed " << seed << " at s " << s;
      if (std::abs(d) - reach - hw > 2.5 || p.material == Material::kPole) continue;
      for (int k = int(std::ceil(s - along)); k <= int(std::floor(s + along)); ++k)
        near[{d > 0 ? 1 : -1, k}] = true;
    }
    for (int side : {-1, 1})
      for (int k = 10; k < 190; ++k, ++samples) lined += near.count({side, k});
    for (const Object& o : town.objects) {
      if (o.moving) continue;
      ++parked;
      double top = 0;
      for (const Primitive& p : o.parts) top = std::max(top, p.centre.z() + p.half.z());
      tall += top > 1.75;  // a car's roof is at 1.49 m
    }
  }
  std::printf(
      "narrow streets: %.0f%% of 1 m slices lined within 2.5 m of the curb; %d of %d "
      "parked vehicles taller than a car\n",
      100 * lined / samples, tall, parked);
  EXPECT_GT(lined / samples, 0.6);
  EXPECT_GT(tall, parked / 6);
  EXPECT_LT(tall, parked / 2);
  int narrow = 0;
  for (uint64_t seed = 1; seed <= 200; ++seed) {
    SequenceConfig base;
    base.seed = seed;
    narrow += vary(base, Variation::parse("narrow")).scene.narrow_street;
  }
  EXPECT_NEAR(narrow / 200.0, 0.5, 0.1);
}

// A camera pitched down by 2 degrees sees the horizon fy tan 2 deg (12.9 px) above the
// principal point; pitched up, as far below it.
TEST(SynthVariation, PitchedCameraPutsTheHorizonAtCyMinusFyTanPitch) {
  Scene scene;  // flat ground, sky above
  const PinholeIntrinsics cam = PinholeIntrinsics::kitti_like(640, 192);
  Renderer r(cam);
  for (double pitch : {2.0, -2.0}) {
    RenderedFrame f;
    r.render(scene, Sequence::optical_mount(1.65, pitch), 0.0, 1.0, &f);
    const double horizon = cam.cy - cam.fy * std::tan(pitch * M_PI / 180.0);
    int first_ground = -1;
    for (int v = 0; v < cam.height && first_ground < 0; ++v)
      if (f.depth.at<float>(v, 320) > 0) first_ground = v;
    EXPECT_EQ(first_ground, int(std::floor(horizon)) + 1) << "pitch " << pitch;
    // Depth along the optical axis of a ground point 10 rows below the horizon:
    // h cos(p) / tan(atan(10 / fy) + p) ... checked as its height: it lies on the ground.
    const int v = first_ground + 10;
    const double d = f.depth.at<float>(v, 320);
    const Eigen::Vector3d ray((320 - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
    const Eigen::Vector3d world = Sequence::optical_mount(1.65, pitch) * (d * ray);
    EXPECT_NEAR(world.z(), 0.0, 1e-4) << "pitch " << pitch;
  }
}

// Two hundred drives' cameras: each draw in its range, the ranges covered, one in four
// gray; the sequence's camera has the drawn fx with square pixels.
TEST(SynthVariation, DrawnCamerasStayInTheirRanges) {
  const Variation all = Variation::parse("all");
  double lo_f = 9, hi_f = 0, lo_h = 9, hi_h = 0;
  int gray = 0;
  for (uint64_t seed = 1; seed <= 200; ++seed) {
    SequenceConfig base;
    base.seed = seed;
    const SequenceConfig c = vary(base, all);
    EXPECT_GE(c.camera_height, 1.2);
    EXPECT_LE(c.camera_height, 2.2);
    EXPECT_LE(std::abs(c.mount_pitch_deg), 3.0);
    EXPECT_GE(c.fx_ratio, 0.45);
    EXPECT_LE(c.fx_ratio, 1.2);
    EXPECT_GE(c.sensor.gamma, 0.8);
    EXPECT_LE(c.sensor.gamma, 1.25);
    lo_f = std::min(lo_f, c.fx_ratio);
    hi_f = std::max(hi_f, c.fx_ratio);
    lo_h = std::min(lo_h, c.camera_height);
    hi_h = std::max(hi_h, c.camera_height);
    gray += c.sensor.gray;
  }
  EXPECT_LT(lo_f, 0.5);
  EXPECT_GT(hi_f, 1.1);
  EXPECT_LT(lo_h, 1.3);
  EXPECT_GT(hi_h, 2.1);
  EXPECT_NEAR(gray / 200.0, 0.25, 0.08);
  SequenceConfig c;
  c.frames = 3;
  c.fx_ratio = 0.8;
  const Sequence seq(c);
  EXPECT_DOUBLE_EQ(seq.camera().fx, 512.0);
  EXPECT_DOUBLE_EQ(seq.camera().fy, 512.0);
  EXPECT_EQ(Variation::parse("layout,sensor").names(), "layout,sensor");
  EXPECT_EQ(Variation::parse("none").names(), "none");
  try {
    Variation::parse("layout,fog");
    ADD_FAILURE() << "an unknown variation was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'fog'"), std::string::npos) << e.what();
  }
}

// The sensor by value, on flat frames: gamma, exposure, white balance, gray, vignetting,
// noise and blur, each against its formula.
TEST(SynthSensor, EachStageFollowsItsFormula) {
  const cv::Mat flat(96, 320, CV_8UC3, cv::Scalar(64, 128, 32));
  auto apply = [&](const SensorConfig& s, uint64_t seed = 1) {
    cv::Mat m = flat.clone();
    apply_sensor(s, seed, &m);
    return m;
  };
  SensorConfig s;
  EXPECT_TRUE(s.ideal());
  EXPECT_EQ(cv::norm(apply(s), flat, cv::NORM_INF), 0.0);
  s.gamma = 2.0;  // 255 (64 / 255)^(1/2) = 127.75
  EXPECT_EQ(apply(s).at<cv::Vec3b>(10, 10)[0], 128);
  s = SensorConfig();
  s.exposure = 1.5;  // 96, 192, 48
  EXPECT_EQ(apply(s).at<cv::Vec3b>(10, 10), cv::Vec3b(96, 192, 48));
  s = SensorConfig();
  s.white_balance = Eigen::Vector3f(1.25f, 1.0f, 0.5f);
  EXPECT_EQ(apply(s).at<cv::Vec3b>(10, 10), cv::Vec3b(80, 128, 16));
  s = SensorConfig();
  s.gray = true;  // 0.299 64 + 0.587 128 + 0.114 32 = 98.04
  EXPECT_EQ(apply(s).at<cv::Vec3b>(10, 10), cv::Vec3b(98, 98, 98));
  s = SensorConfig();
  s.vignetting = 0.5;  // the corner keeps half, the centre nearly all
  EXPECT_EQ(apply(s).at<cv::Vec3b>(0, 0)[1], 64);
  EXPECT_GE(apply(s).at<cv::Vec3b>(48, 160)[1], 127);
  s = SensorConfig();
  s.noise = 0.02;  // 5.1 of 255
  cv::Mat a = apply(s, 1), b = apply(s, 2), diff;
  a.convertTo(diff, CV_32FC3);
  cv::Mat base;
  flat.convertTo(base, CV_32FC3);
  diff -= base;
  cv::Scalar mean, std;
  cv::meanStdDev(diff.reshape(1), mean, std);
  EXPECT_NEAR(std[0], 5.1, 0.25);
  EXPECT_NEAR(mean[0], 0.0, 0.1);
  EXPECT_GT(cv::norm(a, b, cv::NORM_L1), 1e4);             // another frame, other noise
  EXPECT_EQ(cv::norm(a, apply(s, 1), cv::NORM_INF), 0.0);  // the same frame, the same
  s = SensorConfig();
  s.blur = 1.0;  // a bright dot spreads with its total kept: peak 1 / (2 pi) of it
  cv::Mat dot(41, 41, CV_8UC3, cv::Scalar::all(0));
  dot.at<cv::Vec3b>(20, 20) = cv::Vec3b(255, 255, 255);
  apply_sensor(s, 1, &dot);
  EXPECT_NEAR(dot.at<cv::Vec3b>(20, 20)[0], 255 / (2 * M_PI), 1.5);
  EXPECT_NEAR(cv::sum(dot)[0], 255.0, 8.0);
}

// rcvc_synth --vary intrinsics: every drive in its own date folder with its own
// calibration, the drawn fx in it; an unknown variation is named, exit 2.
TEST(SynthVariation, RcvcSynthWritesEachDrivesOwnCalibration) {
  const fs::path root = rcvc_test::fresh_dir("rcvc_vary");
  const std::string log = (root / "log.txt").string();
  const pid_t pid =
      rcvc_test::spawn({RCVC_SYNTH_BIN, "--out", (root / "d").string(), "--drives", "2",
                        "--test-drives", "1", "--frames", "3", "--width", "160", "--height", "48",
                        "--seed", "4", "--vary", "intrinsics,sensor"},
                       log);
  ASSERT_EQ(rcvc_test::wait_for(pid, 120), 0) << rcvc_test::read_bytes(log);
  for (int drive = 1; drive <= 2; ++drive) {
    SequenceConfig base;
    base.seed = 4 * 1000 + drive;
    const double fx = vary(base, Variation::parse("intrinsics")).fx_ratio * 160;
    const std::string date = "2026_01_0" + std::to_string(drive);
    const std::vector<double> p =
        rcvc_test::calib_row(root / "d" / date / "calib_cam_to_cam.txt", "P_rect_02:");
    ASSERT_EQ(p.size(), 12u) << date;
    EXPECT_NEAR(p[0], fx, 1e-6) << date;
    EXPECT_NEAR(p[5], fx, 1e-6) << date;
    EXPECT_TRUE(
        fs::exists(root / "d" / date / (date + "_drive_000" + std::to_string(drive) + "_sync") /
                   "image_02/data/0000000002.png"));
  }
  const pid_t bad = rcvc_test::spawn(
      {RCVC_SYNTH_BIN, "--out", (root / "e").string(), "--vary", "layout,fog"}, log);
  EXPECT_EQ(rcvc_test::wait_for(bad, 60), 2);
  EXPECT_NE(rcvc_test::read_bytes(log).find("'fog'"), std::string::npos)
      << rcvc_test::read_bytes(log);
  fs::remove_all(root);
}
