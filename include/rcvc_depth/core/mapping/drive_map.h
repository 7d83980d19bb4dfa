// A recorded drive fused into maps (rcvc_map): every frame's depth through the depth
// pipeline (the nodelet's rules: crop, scale, the cloud's range and edge filters), its cloud
// moved into the world by the drive's pose and ray-cast into an OccupancyMap; where the
// drive has ground-truth depth (the synthetic drives), the same frames' true depth into a
// second map through the same code, and the two compared. No ROS; LibTorch stays out of
// this header.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "rcvc_depth/core/geometry/pinhole.h"
#include "rcvc_depth/core/infer/depth_pipeline.h"
#include "rcvc_depth/core/kitti/drive.h"
#include "rcvc_depth/core/mapping/occupancy_map.h"

namespace rcvc_depth {
namespace core {

struct DriveMapConfig {
  MapConfig map;
  DepthSettings depth;  // decimation, max_depth and edge_threshold of the clouds
  int first = 0;        // the first frame
  int frames = 0;       // frames to fuse (0: to the end)
  int stride = 1;       // every n-th frame
  double tolerance = 0.5;  // metres, of the comparison's *_within figures
};

struct DriveMaps {
  OccupancyMap predicted;
  std::optional<OccupancyMap> truth;  // the drive's true depth, where it has it
  std::optional<MapComparison> comparison;
  size_t clouds = 0;
  size_t points = 0;            // inserted into the predicted map, all clouds
  double infer_ms = 0;          // mean, per frame (the depth pipeline)
  double fuse_ms = 0;           // mean, per cloud (ray casting into the predicted map)
};

// `model`: the depth model to run (its card must say metric: a map needs metres); null
// maps the true depth only (into `predicted`; no comparison). Throws std::runtime_error when
// the model's depth is not metres or a frame cannot be read.
DriveMaps map_drive(const kitti::DriveFrames& drive, std::shared_ptr<DepthModel> model,
                    const DriveMapConfig& config);

// The comparison's figures by name (rcvc_map's JSON keys), and as text: "name: value" a
// line (what rcvc_map prints).
std::vector<std::pair<std::string, double>> figures(const MapComparison& m);
std::string describe(const MapComparison& m);

}  // namespace core
}  // namespace rcvc_depth
