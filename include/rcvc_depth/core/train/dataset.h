// A reader for the KITTI raw layout (real KITTI drives and our synthetic ones) and the
// KITTI odometry layout (a sequence folder: image_0/%06d.png, calib.txt, poses.txt):
// snippets of frames (0, -1, +1) from Monodepth2-style split files (odometry: every
// frame with both neighbours), intrinsics per drive, several datasets mixed by weight,
// Monodepth2's augmentation (plus gray inputs), and a multi-threaded loader.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <deque>
#include <future>
#include <map>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/kitti/calibration.h"
#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {

// One dataset of a training mix.
struct DataSource {
  std::string root;
  std::string split_file;  // raw layout: the split list; odometry layout: unused
  // Share of each epoch's samples drawn from this source (weights are normalised over the
  // sources; 0 for all: each source its natural size). A source smaller than its share
  // repeats its snippets (each repeat has its own augmentation); no source is cut.
  double weight = 0;
};

// "ROOT[#SPLIT][=WEIGHT], ..." -> sources (a SPLIT relative to its ROOT; default_split
// for raw-layout roots without one). Throws std::invalid_argument on a bad weight.
std::vector<DataSource> parse_data_sources(const std::string& text,
                                           const std::string& default_split);

struct DatasetConfig {
  std::string root;        // folder holding <date>/... and splits/
  std::string split_file;  // path of the split list
  // Several datasets mixed (they replace root / split_file when given).
  std::vector<DataSource> sources;
  int width = 640, height = 192;  // training resolution
  std::vector<int> frame_ids{0, -1, 1};
  bool augment = true;  // colour jitter (p = 0.5) and horizontal flip (p = 0.5)
  // With augment: the networks' inputs turned gray (replicated to three channels) with
  // this probability, as a gray camera sees (the losses keep the frames as recorded).
  double gray_probability = 0;
  uint64_t seed = 0;
  // Known poses: read each drive's poses.txt (camera-to-world 3x4 per line, line i =
  // frame i, the KITTI raw layout rcvc_synth writes) and give every sample the relative
  // pose of each source frame. A drive without a readable poses.txt is an error.
  bool load_poses = false;
  // Per-sample statistics of the ground truth (proj_depth/groundtruth) where it exists:
  // the 95th / 5th percentile ratio of the target's depth (training logs put it beside
  // the prediction's).
  bool ground_truth_stats = false;
};

// The relative pose T (target -> source: p_source = T p_target) from camera-to-world
// poses, as PoseNet's output and Monodepth2's warping use it: T = inv(T_w_src) T_w_tgt.
// `flipped`: the images were mirrored horizontally (augmentation), so is the motion:
// S T S with S = diag(-1, 1, 1, 1).
torch::Tensor relative_pose(const torch::Tensor& T_world_target,
                            const torch::Tensor& T_world_source, bool flipped);

struct Sample {
  std::map<int, torch::Tensor> images;  // [3, H, W] in [0, 1], the loss sees these
  std::map<int, torch::Tensor> inputs;  // colour-jittered copies for the networks
  torch::Tensor K;                      // [4, 4] at H x W
  std::map<int, torch::Tensor> poses;   // with load_poses: source id -> T [4, 4] (float)
  double gt_ratio = -1;                 // with ground_truth_stats: p95 / p5 of GT depth
  kitti::SplitEntry entry;
};

class KittiDataset {
 public:
  explicit KittiDataset(const DatasetConfig& config);

  size_t size() const { return entries_.size(); }
  const std::vector<kitti::SplitEntry>& entries() const { return entries_; }
  const std::vector<DataSource>& sources() const { return sources_; }
  kitti::DataLayout layout(int source) const { return layouts_.at(size_t(source)); }
  // Snippets of each source in one epoch (after the mixing weights).
  std::vector<size_t> source_counts() const;
  // Deterministic: the augmentation depends only on (seed, epoch, index).
  Sample get(size_t index, int epoch = 0) const;
  std::string image_path(const kitti::SplitEntry& e, int frame) const;

 private:
  std::string root_of(const kitti::SplitEntry& e) const {
    return sources_.at(size_t(e.source)).root;
  }
  torch::Tensor normalised_intrinsics(const kitti::SplitEntry& e) const;

  DatasetConfig config_;
  std::vector<DataSource> sources_;
  std::vector<kitti::DataLayout> layouts_;
  std::vector<kitti::SplitEntry> entries_;
  // Keyed by "<source>/<date folder>" and "<source>/<drive folder>".
  mutable std::map<std::string, torch::Tensor> intrinsics_;
  mutable std::map<std::string, std::vector<torch::Tensor>> poses_;
  mutable std::mutex mutex_;
};

struct TrainBatch {
  std::map<int, torch::Tensor> images, inputs;  // [B, 3, H, W]
  torch::Tensor K;                              // [B, 4, 4]
  std::map<int, torch::Tensor> poses;           // with load_poses: id -> [B, 4, 4]
  std::vector<double> gt_ratios;                // with ground_truth_stats (-1: none)
  std::vector<size_t> indices;
};

// Shuffles per epoch from the seed and loads batches on `workers` threads, a few
// batches ahead. Drops the last incomplete batch.
// Distributed sampling (rank, world_size): the epoch's order is the same on every rank
// (shared seed); global batch g is order[g B W, (g + 1) B W) and rank r loads its r-th
// slice of B, so the ranks see disjoint samples whose union is what one process with
// batch B W would see.
class DataLoader {
 public:
  DataLoader(const KittiDataset& dataset, int batch_size, int workers, uint64_t seed,
             bool shuffle = true, int rank = 0, int world_size = 1);
  // Batches of this rank per epoch (= global batches).
  size_t batches_per_epoch() const { return dataset_.size() / (size_t(batch_size_) * world_); }
  // The order of sample indices of an epoch.
  std::vector<size_t> epoch_order(int epoch) const;
  // This rank's part of global batch `b` of epoch `epoch` (prefetches the following ones).
  TrainBatch get(int epoch, size_t b);
  // Dataset indices of this rank's part of global batch `b`.
  std::vector<size_t> batch_indices(int epoch, size_t b) const;

 private:
  TrainBatch load(int epoch, size_t b) const;
  const KittiDataset& dataset_;
  int batch_size_, workers_;
  uint64_t seed_;
  bool shuffle_;
  size_t rank_, world_;
  std::map<std::pair<int, size_t>, std::shared_future<TrainBatch>> pending_;
};

}  // namespace core
}  // namespace rcvc_depth
