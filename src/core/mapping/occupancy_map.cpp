// OccupancyMap: clouds ray-cast into an OctoMap, its voxels, its file.
#include "rcvc_depth/core/mapping/occupancy_map.h"

#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>
#include <unordered_map>

#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {

OccupancyMap::OccupancyMap(const MapConfig& config)
    : config_(config), tree_(std::make_unique<octomap::OcTree>(config.resolution)) {
  if (!(config.resolution > 0)) {
    throw std::invalid_argument("OccupancyMap: the resolution must be > 0 metres");
  }
  tree_->setProbHit(config.prob_hit);
  tree_->setProbMiss(config.prob_miss);
  tree_->setClampingThresMin(config.clamp_min);
  tree_->setClampingThresMax(config.clamp_max);
}

OccupancyMap::~OccupancyMap() = default;
OccupancyMap::OccupancyMap(OccupancyMap&&) noexcept = default;
OccupancyMap& OccupancyMap::operator=(OccupancyMap&&) noexcept = default;

size_t OccupancyMap::insert(const cv::Mat& points, const Pose34& T) {
  if (points.type() != CV_32FC3) {
    throw std::invalid_argument("OccupancyMap::insert: points must be CV_32FC3 (x, y, z)");
  }
  octomap::Pointcloud cloud;
  cloud.reserve(points.total());
  for (int r = 0; r < points.rows; ++r) {
    const cv::Vec3f* row = points.ptr<cv::Vec3f>(r);
    for (int c = 0; c < points.cols; ++c) {
      const cv::Vec3f& p = row[c];
      if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) continue;
      cloud.push_back(float(T[0] * p[0] + T[1] * p[1] + T[2] * p[2] + T[3]),
                      float(T[4] * p[0] + T[5] * p[1] + T[6] * p[2] + T[7]),
                      float(T[8] * p[0] + T[9] * p[1] + T[10] * p[2] + T[11]));
    }
  }
  const octomap::point3d origin{float(T[3]), float(T[7]), float(T[11])};
  // discretize: one ray per end voxel (a dense cloud has many points a voxel), the update
  // octomap_server makes.
  tree_->insertPointCloud(cloud, origin, config_.max_range, /*lazy_eval=*/false,
                          /*discretize=*/true);
  if (clouds_ == 0) first_ = T;
  ++clouds_;
  trajectory_.emplace_back(T[3], T[7], T[11]);
  return cloud.size();
}

namespace {

// Calls f(centre) for each voxel (at the tree's resolution) of each leaf whose state `want`
// accepts; a pruned leaf stands for (size / resolution)^3 voxels.
template <typename Want, typename F>
void for_each_voxel(const octomap::OcTree& tree, Want want, F f) {
  const double res = tree.getResolution();
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (!want(tree.isNodeOccupied(*it))) continue;
    const int n = int(std::lround(it.getSize() / res));
    const double x0 = it.getX() - 0.5 * it.getSize() + 0.5 * res;
    const double y0 = it.getY() - 0.5 * it.getSize() + 0.5 * res;
    const double z0 = it.getZ() - 0.5 * it.getSize() + 0.5 * res;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        for (int k = 0; k < n; ++k) f(cv::Point3d(x0 + i * res, y0 + j * res, z0 + k * res));
      }
    }
  }
}

bool is_occupied(bool occupied) { return occupied; }
bool is_free(bool occupied) { return !occupied; }

}  // namespace

std::vector<cv::Point3d> OccupancyMap::occupied_voxels() const {
  std::vector<cv::Point3d> out;
  for_each_voxel(*tree_, is_occupied, [&](const cv::Point3d& p) { out.push_back(p); });
  return out;
}

std::vector<cv::Point3d> OccupancyMap::free_voxels() const {
  std::vector<cv::Point3d> out;
  for_each_voxel(*tree_, is_free, [&](const cv::Point3d& p) { out.push_back(p); });
  return out;
}

int OccupancyMap::state(const cv::Point3d& p) const {
  const octomap::OcTreeNode* node = tree_->search(p.x, p.y, p.z);
  if (node == nullptr) return -1;
  return tree_->isNodeOccupied(node) ? 1 : 0;
}

void OccupancyMap::write_bt(const std::string& path) const {
  std::ostringstream bytes;
  if (!tree_->writeBinaryConst(bytes)) {
    throw std::runtime_error("OccupancyMap::write_bt: OctoMap could not serialise the map");
  }
  kitti::write_text_atomic(path, bytes.str());
}


namespace {

// The share of `d` at most `bound` (0 when empty).
double share_within(const std::vector<double>& d, double bound) {
  if (d.empty()) return 0.0;
  return double(std::count_if(d.begin(), d.end(), [bound](double x) { return x <= bound; })) /
         double(d.size());
}

}  // namespace

MapComparison compare_maps(const OccupancyMap& predicted, const OccupancyMap& truth,
                           double tolerance) {
  if (std::abs(predicted.config().resolution - truth.config().resolution) > 1e-9) {
    throw std::invalid_argument("compare_maps: the maps have different resolutions");
  }
  MapComparison m;
  size_t hit = 0;
  const std::vector<cv::Point3d> p_occ = predicted.occupied_voxels();
  const std::vector<cv::Point3d> t_occ = truth.occupied_voxels();
  for (const cv::Point3d& v : p_occ) hit += truth.state(v) == 1;
  m.predicted_occupied = p_occ.size();
  m.occupied_precision = p_occ.empty() ? 0.0 : double(hit) / double(p_occ.size());
  hit = 0;
  for (const cv::Point3d& v : t_occ) hit += predicted.state(v) == 1;
  m.true_occupied = t_occ.size();
  m.occupied_recall = t_occ.empty() ? 0.0 : double(hit) / double(t_occ.size());

  size_t known = 0, agree = 0;
  for_each_voxel(predicted.tree(), is_free, [&](const cv::Point3d& v) {
    ++m.predicted_free;
    const int s = truth.state(v);
    known += s >= 0;
    agree += s == 0;
  });
  m.free_precision = known == 0 ? 0.0 : double(agree) / double(known);
  agree = 0;
  for_each_voxel(truth.tree(), is_free, [&](const cv::Point3d& v) {
    ++m.true_free;
    agree += predicted.state(v) == 0;
  });
  m.free_recall = m.true_free == 0 ? 0.0 : double(agree) / double(m.true_free);

  std::vector<double> d = nearest_distances(p_occ, t_occ, 1.0);
  // A voxel "within" the tolerance: its centre that near; 1e-9 keeps exact matches (0) and
  // neighbours at exactly the tolerance in.
  m.tolerance = tolerance > 0 ? tolerance : 0.0;
  m.occupied_precision_within =
      tolerance > 0 ? share_within(d, tolerance + 1e-9) : m.occupied_precision;
  m.occupied_recall_within =
      tolerance > 0 ? share_within(nearest_distances(t_occ, p_occ, 1.0), tolerance + 1e-9)
                    : m.occupied_recall;
  if (!d.empty()) {
    const size_t mid = d.size() / 2, p90 = std::min(d.size() - 1, d.size() * 9 / 10);
    std::nth_element(d.begin(), d.begin() + long(mid), d.end());
    m.median_distance = d[mid];
    std::nth_element(d.begin(), d.begin() + long(p90), d.end());
    m.p90_distance = d[p90];
  }
  return m;
}

std::vector<double> nearest_distances(const std::vector<cv::Point3d>& query,
                                      const std::vector<cv::Point3d>& reference, double cell) {
  std::vector<double> out(query.size(), std::numeric_limits<double>::infinity());
  if (reference.empty() || query.empty()) return out;
  if (!(cell > 0)) throw std::invalid_argument("nearest_distances: the cell must be > 0");
  auto index = [cell](double v) { return int64_t(std::floor(v / cell)); };
  auto key = [](int64_t i, int64_t j, int64_t k) {
    return ((i & 0x1FFFFF) << 42) | ((j & 0x1FFFFF) << 21) | (k & 0x1FFFFF);
  };
  std::unordered_map<int64_t, std::vector<cv::Point3d>> grid;
  int64_t lo[3] = {INT64_MAX, INT64_MAX, INT64_MAX}, hi[3] = {INT64_MIN, INT64_MIN, INT64_MIN};
  for (const cv::Point3d& p : reference) {
    const int64_t c[3] = {index(p.x), index(p.y), index(p.z)};
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], c[a]), hi[a] = std::max(hi[a], c[a]);
    grid[key(c[0], c[1], c[2])].push_back(p);
  }
  for (size_t q = 0; q < query.size(); ++q) {
    const cv::Point3d& p = query[q];
    const int64_t c[3] = {index(p.x), index(p.y), index(p.z)};
    int64_t reach = 0;  // the ring beyond which no reference cell lies
    for (int a = 0; a < 3; ++a) reach = std::max({reach, std::abs(c[a] - lo[a]), std::abs(hi[a] - c[a])});
    double best2 = std::numeric_limits<double>::infinity();
    for (int64_t r = 0; r <= reach; ++r) {
      // The cells at Chebyshev distance r from c (the shell).
      for (int64_t i = -r; i <= r; ++i) {
        for (int64_t j = -r; j <= r; ++j) {
          const bool face = std::abs(i) == r || std::abs(j) == r;
          for (int64_t k = -r; k <= r; k += face ? 1 : 2 * std::max<int64_t>(r, 1)) {
            auto it = grid.find(key(c[0] + i, c[1] + j, c[2] + k));
            if (it == grid.end()) continue;
            for (const cv::Point3d& s : it->second) {
              const cv::Point3d d = s - p;
              best2 = std::min(best2, d.dot(d));
            }
          }
        }
      }
      // Cells of the next shells are at least r * cell away.
      if (best2 <= (double(r) * cell) * (double(r) * cell)) break;
    }
    out[q] = std::sqrt(best2);
  }
  return out;
}

cv::Mat top_view(const OccupancyMap& map, double camera_height, double metres_per_pixel) {
  const Pose34& T = map.first_pose();
  const cv::Point3d right(T[0], T[4], T[8]), up(-T[1], -T[5], -T[9]), fwd(T[2], T[6], T[10]);
  const cv::Point3d c0(T[3], T[7], T[11]);
  double mpp = metres_per_pixel > 0 ? metres_per_pixel : map.config().resolution;
  std::vector<cv::Point3d> v = map.occupied_voxels();
  // (right, forward, height above the road) of each voxel and camera centre.
  auto frame = [&](const cv::Point3d& p) {
    const cv::Point3d d = p - c0;
    return cv::Point3d(d.dot(right), d.dot(fwd), d.dot(up) + camera_height);
  };
  for (cv::Point3d& p : v) p = frame(p);
  std::vector<cv::Point3d> path;
  for (const cv::Point3d& p : map.trajectory()) path.push_back(frame(p));
  double x0 = 0, x1 = 0, y0 = 0, y1 = 0;
  for (const auto* set : {&v, &path}) {
    for (const cv::Point3d& p : *set) {
      x0 = std::min(x0, p.x), x1 = std::max(x1, p.x), y0 = std::min(y0, p.y), y1 = std::max(y1, p.y);
    }
  }
  const double margin = 2.0;
  mpp = std::max(mpp, std::max(x1 - x0, y1 - y0) / 3000.0);  // at most 3000 pixels a side
  const int w = int(std::ceil((x1 - x0 + 2 * margin) / mpp)),
            h = int(std::ceil((y1 - y0 + 2 * margin) / mpp));
  auto pixel = [&](const cv::Point3d& p) {
    return cv::Point(int((p.x - x0 + margin) / mpp), int((y1 + margin - p.y) / mpp));
  };
  // Low voxels first, so that a pixel shows its column's highest voxel.
  std::sort(v.begin(), v.end(), [](const cv::Point3d& a, const cv::Point3d& b) { return a.z < b.z; });
  cv::Mat level(h, w, CV_8UC1, cv::Scalar(0)), seen(h, w, CV_8UC1, cv::Scalar(0));
  for (const cv::Point3d& p : v) {
    const cv::Point q = pixel(p);
    if (q.x < 0 || q.y < 0 || q.x >= w || q.y >= h) continue;
    // -0.5 m .. 4.5 m above the road to 0 .. 255.
    level.at<uint8_t>(q) = cv::saturate_cast<uint8_t>((p.z + 0.5) / 5.0 * 255.0);
    seen.at<uint8_t>(q) = 255;
  }
  cv::Mat out;
  cv::applyColorMap(level, out, cv::COLORMAP_JET);
  out.setTo(cv::Scalar(40, 40, 40), seen == 0);
  for (size_t i = 1; i < path.size(); ++i) {
    cv::line(out, pixel(path[i - 1]), pixel(path[i]), cv::Scalar(255, 255, 255), 2);
  }
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
