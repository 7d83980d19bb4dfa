// core/mapping: clouds ray-cast into an OctoMap, maps compared voxel by voxel, the nearest
// distances, the cloud's edge filter, the .bt file; and rcvc_map on a short synthetic drive
// no model trained on, the shipped metric model's map against the map of the true depth.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <cmath>
#include <limits>
#include <random>

#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/mapping/occupancy_map.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;

namespace {

const Pose34 kIdentity = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};

// A wall facing the camera at depth z (optical frame), 4 m wide and 2 m high, points 5 cm apart.
cv::Mat wall(double z) {
  cv::Mat p(41, 81, CV_32FC3);
  for (int r = 0; r < p.rows; ++r) {
    for (int c = 0; c < p.cols; ++c) {
      p.at<cv::Vec3f>(r, c) = cv::Vec3f(float(-2.0 + 0.05 * c), float(-1.0 + 0.05 * r), float(z));
    }
  }
  return p;
}

}  // namespace

TEST(OccupancyMap, RaysMarkFreeSpaceUpToTheWallAndTheWallOccupied) {
  OccupancyMap map;  // 0.2 m voxels, rays cut at 20 m
  cv::Mat pts = wall(10.1);
  pts.at<cv::Vec3f>(0, 0) = cv::Vec3f(std::nanf(""), 0.f, 0.f);  // no point there
  EXPECT_EQ(map.insert(pts, kIdentity), size_t(41 * 81 - 1));
  EXPECT_EQ(map.state({0.1, 0.1, 10.1}), 1);   // the wall's voxel
  EXPECT_EQ(map.state({0.1, 0.1, 5.1}), 0);    // between camera and wall
  EXPECT_EQ(map.state({0.1, 0.1, 12.1}), -1);  // behind it: never observed
  EXPECT_EQ(map.state({0.1, 5.1, 5.1}), -1);   // beside the rays
  // The wall covers 4 m x 2 m at 0.2 m: 20 x 10 voxels plus the edges' partial voxels.
  const size_t occupied = map.occupied_voxels().size();
  EXPECT_GE(occupied, size_t(20 * 10));
  EXPECT_LE(occupied, size_t(21 * 11));
  for (const cv::Point3d& v : map.occupied_voxels()) EXPECT_NEAR(v.z, 10.1, 0.1 + 1e-9);

  // Moved by a pose: the camera 3 m along x, looking the same way.
  OccupancyMap moved;
  moved.insert(wall(10.1), {1, 0, 0, 3, 0, 1, 0, 0, 0, 0, 1, 0});
  EXPECT_EQ(moved.state({3.1, 0.1, 10.1}), 1);
  EXPECT_EQ(moved.state({-1.7, 0.1, 10.1}), -1);  // left of the moved wall (x < 1)
  EXPECT_EQ(moved.state({3.1, 0.1, 0.5}), 0);     // the rays start at the moved camera
  EXPECT_EQ(moved.state({0.1, 0.1, 0.5}), -1);    // not at the world's origin
  ASSERT_EQ(moved.trajectory().size(), 1u);
  EXPECT_DOUBLE_EQ(moved.trajectory()[0].x, 3.0);
}

TEST(OccupancyMap, RaysLongerThanTheMaximumRangeAreFreeUpToItAndOccupyNothing) {
  EXPECT_EQ(MapConfig().max_range, 20.0);  // the default docs/mapping.md chose
  MapConfig c;
  c.max_range = 8.0;
  OccupancyMap map(c);
  map.insert(wall(10.1), kIdentity);
  EXPECT_EQ(map.occupied_voxels().size(), 0u);
  EXPECT_EQ(map.state({0.1, 0.1, 5.1}), 0);
  EXPECT_EQ(map.state({0.1, 0.1, 10.1}), -1);
  EXPECT_THROW(map.insert(cv::Mat(2, 2, CV_32FC1), kIdentity), std::invalid_argument);
}

TEST(OccupancyMap, ComparisonOfAMapWithItselfAndWithAWallTwoVoxelsBehind) {
  OccupancyMap truth, same, behind;
  truth.insert(wall(10.1), kIdentity);
  same.insert(wall(10.1), kIdentity);
  behind.insert(wall(10.5), kIdentity);  // 0.4 m = 2 voxels farther
  const MapComparison s = compare_maps(same, truth);
  EXPECT_DOUBLE_EQ(s.occupied_precision, 1.0);
  EXPECT_DOUBLE_EQ(s.occupied_recall, 1.0);
  EXPECT_DOUBLE_EQ(s.free_precision, 1.0);
  EXPECT_DOUBLE_EQ(s.free_recall, 1.0);
  EXPECT_DOUBLE_EQ(s.median_distance, 0.0);

  const MapComparison b = compare_maps(behind, truth);
  EXPECT_DOUBLE_EQ(b.occupied_precision, 0.0);  // none of its wall voxels is the true wall
  EXPECT_DOUBLE_EQ(b.occupied_recall, 0.0);     // the true wall's voxels are free in it
  EXPECT_NEAR(b.median_distance, 0.4, 1e-6);    // each voxel two voxels behind its true one
  // Its free voxels the truth observed: all free there except the true wall's layer, which
  // its rays cross. The rays' cone grows as z^2, so that layer (0.2 m at 10 m) holds about
  // 10^2 * 0.2 / (10^3 / 3 + 10^2 * 0.2) = 5.7 % of them.
  EXPECT_NEAR(b.free_precision, 1.0 - 20.0 / 353.3, 0.02);
  // Its rays end at the same x, y but 0.4 m farther: a cone narrower by 10.1 / 10.5 on each
  // side, which covers (10.1 / 10.5)^2 = 92.5 % of the true free cone's cross-section.
  EXPECT_NEAR(b.free_recall, (10.1 / 10.5) * (10.1 / 10.5), 0.02);
  OccupancyMap coarse(MapConfig{0.4});
  EXPECT_THROW(compare_maps(coarse, truth), std::invalid_argument);
}

TEST(OccupancyMap, NearestDistancesMatchABruteForceSearch) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-20, 20);
  std::vector<cv::Point3d> ref(400), query(300);
  for (auto& p : ref) p = {u(rng), 0.1 * u(rng), u(rng)};
  for (auto& p : query) p = {u(rng) * 1.5, u(rng), u(rng) * 1.5};  // some far outside ref
  const std::vector<double> d = nearest_distances(query, ref, 1.0);
  ASSERT_EQ(d.size(), query.size());
  for (size_t q = 0; q < query.size(); ++q) {
    double best = std::numeric_limits<double>::infinity();
    for (const auto& r : ref) best = std::min(best, cv::norm(r - query[q]));
    EXPECT_NEAR(d[q], best, 1e-12) << q;
  }
  EXPECT_TRUE(std::isinf(nearest_distances(query, {}, 1.0)[0]));
}

TEST(OccupancyMap, WritesABinaryOctoMapThatOctoMapReadsBack) {
  OccupancyMap map;
  map.insert(wall(10.1), kIdentity);
  const auto dir = rcvc_test::fresh_dir("rcvc_map_bt");
  const std::string path = (dir / "wall.bt").string();
  map.write_bt(path);
  octomap::OcTree back(0.1);
  ASSERT_TRUE(back.readBinary(path));
  EXPECT_DOUBLE_EQ(back.getResolution(), 0.2);
  size_t occupied = 0;
  for (auto it = back.begin_leafs(); it != back.end_leafs(); ++it) {
    if (back.isNodeOccupied(*it)) occupied += size_t(std::lround(std::pow(it.getSize() / 0.2, 3)));
  }
  EXPECT_EQ(occupied, map.occupied_voxels().size());
  EXPECT_FALSE(rcvc_test::fs::exists(path + ".tmp"));
}

TEST(DepthEdges, BothSidesOfADiscontinuityGoAndSmoothDepthStays) {
  // 10 m on the left half, 20 m on the right; a ramp of 1 % a pixel below.
  cv::Mat depth(4, 10, CV_32FC1);
  for (int c = 0; c < 10; ++c) {
    depth.at<float>(0, c) = depth.at<float>(1, c) = c < 5 ? 10.f : 20.f;
    depth.at<float>(2, c) = depth.at<float>(3, c) = float(10.0 * std::pow(1.01, c));
  }
  cv::Mat d = depth.clone();
  invalidate_depth_edges(d, 0.1);
  for (int c = 0; c < 10; ++c) {
    const bool edge = c == 4 || c == 5;
    EXPECT_EQ(std::isnan(d.at<float>(0, c)), edge) << c;
    // Row 1 also borders the ramp below (10 vs 10.0 .. 10.9 at c < 5: < 10 %; 20 vs ~10.5: edge).
    EXPECT_EQ(std::isnan(d.at<float>(1, c)), c >= 4) << c;
    EXPECT_EQ(std::isnan(d.at<float>(3, c)), false) << c;
  }
  cv::Mat off = depth.clone();
  invalidate_depth_edges(off, 0.0);
  EXPECT_EQ(cv::countNonZero(off != depth), 0);
}

// rcvc_map on 30 frames of a drive of the unseen town (rcvc_synth --seed 11: no model
// trained or was selected on it), the shipped metric model against the true depth through
// the same code, at the tool's defaults (0.2 m voxels, rays cut at 20 m, decimation 2).
class MapDrive : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new rcvc_test::fs::path(rcvc_test::fresh_dir("rcvc_map_drive"));
    const std::string synth = std::string(RCVC_SYNTH_BIN) + " --out " + (*dir_ / "town").string() +
                              " --drives 1 --test-drives 1 --frames 30 --seed 11";
    ASSERT_EQ(rcvc_test::run(synth, *dir_ / "synth.log"), 0);
  }
  static void TearDownTestSuite() { delete dir_; }
  static std::string drive() {
    return (*dir_ / "town" / "2026_01_01" / "2026_01_01_drive_0001_sync").string();
  }
  // Runs rcvc_map; its JSON figures as text.
  static std::string map(const std::string& model, const std::string& name,
                         const std::string& flags = "") {
    const std::string out = (*dir_ / name).string();
    const std::string cmd = std::string(RCVC_MAP_BIN) + " --model " + model + " --out " + out +
                            " --json " + out + ".json --threads 2 " + flags + " " + drive();
    EXPECT_EQ(rcvc_test::run(cmd, *dir_ / (name + ".log")), 0)
        << rcvc_test::read_bytes(*dir_ / (name + ".log"));
    return rcvc_test::read_bytes(out + ".json");
  }
  static double figure(const std::string& json, const std::string& key) {
    const size_t at = json.find("\"" + key + "\": ");
    if (at == std::string::npos) return std::nan("");
    return std::stod(json.substr(at + key.size() + 4));
  }
  static rcvc_test::fs::path* dir_;
};
rcvc_test::fs::path* MapDrive::dir_ = nullptr;

TEST_F(MapDrive, TheShippedMetricModelsMapAgainstTheTrueDepthsMap) {
  const std::string model = std::string(RCVC_SOURCE_DIR) + "/models/default_metric.rcvc";
  const std::string j = map(model, "metric");
  EXPECT_EQ(figure(j, "clouds"), 30);
  for (const char* f : {"metric.bt", "metric.png", "metric_truth.bt", "metric_truth.png"}) {
    EXPECT_TRUE(rcvc_test::fs::exists(*dir_ / f)) << f;
  }
  const double p = figure(j, "occupied_precision_within"), r = figure(j, "occupied_recall_within");
  std::printf("within 0.5 m: precision %.3f recall %.3f; exact %.3f / %.3f; free precision "
              "%.4f recall %.3f; median distance %.3f m\n",
              p, r, figure(j, "occupied_precision"), figure(j, "occupied_recall"),
              figure(j, "free_precision"), figure(j, "free_recall"), figure(j, "median_distance"));
  // Measured (AMD EPYC, 2 threads): 0.700 and 0.879; exact voxels 0.175 / 0.300; free
  // precision 0.992; median distance 0.283 m.
  EXPECT_GE(p, 0.65);
  EXPECT_GE(r, 0.80);
  EXPECT_GE(figure(j, "free_precision"), 0.98);
  EXPECT_LE(figure(j, "median_distance"), 0.45);

  // README: "farther rays made worse maps": rays cut at 40 m instead of 20 m.
  const std::string far = map(model, "metric40", "--max-range 40");
  const double p40 = figure(far, "occupied_precision_within");
  std::printf("rays cut at 40 m: within 0.5 m precision %.3f (20 m: %.3f)\n", p40, p);
  EXPECT_LT(p40, p - 0.05);

  // docs/mapping.md: the flip confidence at 0.99 buys precision for some recall (the two
  // 100-frame drives: +0.11 precision, -0.07 to -0.08 recall) and keeps free space right.
  const std::string conf = map(model, "metric_conf", "--min-confidence 0.99");
  const double pc = figure(conf, "occupied_precision_within");
  const double rc = figure(conf, "occupied_recall_within");
  std::printf("min confidence 0.99: within 0.5 m precision %.3f recall %.3f (off: %.3f / %.3f), "
              "points %.0f of %.0f\n",
              pc, rc, p, r, figure(conf, "points"), figure(j, "points"));
  EXPECT_GE(pc, p + 0.06);
  EXPECT_GE(rc, r - 0.12);
  EXPECT_GE(figure(conf, "free_precision"), 0.98);
  EXPECT_LT(figure(conf, "points"), 0.5 * figure(j, "points"));
}
