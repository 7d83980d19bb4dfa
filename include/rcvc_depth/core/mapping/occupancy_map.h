// An OctoMap of a drive from its depth clouds: each cloud is ray-cast into the map from the
// camera (the voxels along a ray observed free, the one at its end occupied), as
// octomap_server fuses the PointCloud2 a mapper receives; two maps of the same drive are
// compared voxel by voxel; the occupied voxels are drawn from above. OctoMap's library
// (liboctomap-dev) stays out of this header; no LibTorch, no ROS.
#pragma once

#include <array>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/kitti/drive.h"  // Pose34

namespace octomap {
class OcTree;
}  // namespace octomap

namespace rcvc_depth {
namespace core {

struct MapConfig {
  double resolution = 0.2;  // voxel edge, metres
  // Rays longer than this are cut there: the voxels up to it are free, none is occupied
  // (what octomap_server's sensor_model/max_range does). <= 0: no limit. 20 m: on the
  // unseen town, 40 m gave a map with 0.52 of its occupied voxels within 0.5 m of a true
  // one against 0.71 at 20 m, and took 4x the time a cloud (docs/mapping.md).
  double max_range = 20.0;
  // OctoMap's sensor model (octomap_server's defaults): log-odds of a hit and of a miss,
  // clamped to [clamp_min, clamp_max].
  double prob_hit = 0.7, prob_miss = 0.4;
  double clamp_min = 0.12, clamp_max = 0.97;
};

class OccupancyMap {
 public:
  explicit OccupancyMap(const MapConfig& config = MapConfig());
  ~OccupancyMap();
  OccupancyMap(OccupancyMap&&) noexcept;
  OccupancyMap& operator=(OccupancyMap&&) noexcept;

  // Fuses one cloud: `points` CV_32FC3 (organised or not) in the camera's optical frame,
  // NaN where there is no point, moved into the world by `camera_to_world` and cast from
  // the camera centre. Returns the points inserted. Throws std::invalid_argument on a
  // matrix that is not CV_32FC3.
  size_t insert(const cv::Mat& points, const Pose34& camera_to_world);

  size_t clouds() const { return clouds_; }
  const MapConfig& config() const { return config_; }
  const std::vector<cv::Point3d>& trajectory() const { return trajectory_; }
  // The first camera's axes in the world (optical frame: x right, y down, z forward), the
  // frame top_view() draws in; the identity before the first cloud.
  const Pose34& first_pose() const { return first_; }

  // Voxel centres at the map's resolution (pruned leaves expanded).
  std::vector<cv::Point3d> occupied_voxels() const;
  std::vector<cv::Point3d> free_voxels() const;

  // The voxel of `p`: 1 occupied, 0 free, -1 never observed.
  int state(const cv::Point3d& p) const;

  // OctoMap's binary file (octomap_server, octovis, rviz's octomap plugin read it), written
  // to a temporary file beside `path` and renamed. Throws std::runtime_error on failure.
  void write_bt(const std::string& path) const;

  const octomap::OcTree& tree() const { return *tree_; }

 private:
  MapConfig config_;
  std::unique_ptr<octomap::OcTree> tree_;
  size_t clouds_ = 0;
  std::vector<cv::Point3d> trajectory_;  // the camera centres, one per cloud
  Pose34 first_{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
};

// Two maps of the same drive at the same resolution, voxel by voxel (map_compare.cpp).
struct MapComparison {
  size_t predicted_occupied = 0, true_occupied = 0, predicted_free = 0, true_free = 0;
  // Of the predicted occupied voxels, the share occupied in the true map (never observed
  // there counts against: a wall placed behind the true one is wrong).
  double occupied_precision = 0;
  // Of the true occupied voxels, the share occupied in the predicted map.
  double occupied_recall = 0;
  // Of the predicted free voxels that the true map observed, the share free there (a free
  // voxel that is truly occupied is what a planner drives into).
  double free_precision = 0;
  double free_recall = 0;  // of the true free voxels, the share free in the predicted map
  // Median and 90th percentile distance (metres) from a predicted occupied voxel's centre
  // to the nearest true occupied voxel's centre.
  double median_distance = 0, p90_distance = 0;
  // The same with a tolerance: the share of predicted occupied voxels within `tolerance`
  // metres of a true occupied voxel's centre, and of true ones within it of a predicted one
  // (an exact voxel match at 0.2 m asks monocular depth for 1 % at 20 m).
  double tolerance = 0;
  double occupied_precision_within = 0, occupied_recall_within = 0;
};
// `tolerance`: metres, for the *_within figures (<= 0: the exact figures again).
MapComparison compare_maps(const OccupancyMap& predicted, const OccupancyMap& truth,
                           double tolerance = 0.5);

// Of each point of `query`, the distance to the nearest point of `reference` (exact; a
// bucket grid of `cell` metres). Empty reference: +inf each.
std::vector<double> nearest_distances(const std::vector<cv::Point3d>& query,
                                      const std::vector<cv::Point3d>& reference, double cell);

// The map seen from above (bgr8): occupied voxels coloured by height above the first
// camera's road (`camera_height` below it), low blue to high red, the trajectory in white.
// "Up" is minus the first camera's y axis (optical frame: y down). `metres_per_pixel` <= 0:
// the map's resolution.
cv::Mat top_view(const OccupancyMap& map, double camera_height = 1.65,
                 double metres_per_pixel = 0.0);

}  // namespace core
}  // namespace rcvc_depth
