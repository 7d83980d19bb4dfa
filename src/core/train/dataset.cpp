#include "rcvc_depth/core/train/dataset.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

#include "rcvc_depth/core/eval/metrics.h"
#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace {

using synth::Rng;

namespace fs = std::filesystem;

struct Jitter {
  bool on = false, flip = false, gray = false;
  float brightness = 1, contrast = 1, saturation = 1, hue = 0;
};

// Monodepth2: ColorJitter(0.2, 0.2, 0.2, 0.1) with probability 0.5, flip with 0.5.
// Gray inputs with probability `gray` (drawn last: the other draws are as before).
Jitter draw_jitter(uint64_t seed, int epoch, size_t index, bool augment, double gray) {
  Jitter j;
  if (!augment) return j;
  Rng rng(seed * 1000003ull + uint64_t(epoch) * 7919ull + index * 104729ull + 1);
  j.flip = rng.chance(0.5);
  j.on = rng.chance(0.5);
  j.brightness = float(rng.uniform(0.8, 1.2));
  j.contrast = float(rng.uniform(0.8, 1.2));
  j.saturation = float(rng.uniform(0.8, 1.2));
  j.hue = float(rng.uniform(-0.1, 0.1));
  if (gray > 0) j.gray = rng.chance(gray);
  return j;
}

cv::Mat to_gray3(const cv::Mat& rgb) {  // CV_32FC3 -> the same with R = G = B = luma
  cv::Mat gray, out;
  cv::cvtColor(rgb, gray, cv::COLOR_RGB2GRAY);
  cv::cvtColor(gray, out, cv::COLOR_GRAY2RGB);
  return out;
}

cv::Mat apply_jitter(const cv::Mat& rgb, const Jitter& j) {  // CV_32FC3 in [0, 1]
  cv::Mat x = rgb * j.brightness;
  cv::min(x, 1.0, x);
  cv::Mat gray;
  cv::cvtColor(x, gray, cv::COLOR_RGB2GRAY);
  const double mean = cv::mean(gray)[0];
  x = x * j.contrast + cv::Scalar::all((1.0 - j.contrast) * mean);  // all channels
  cv::min(cv::max(x, 0.0), 1.0, x);
  cv::cvtColor(x, gray, cv::COLOR_RGB2GRAY);
  cv::Mat gray3;
  cv::cvtColor(gray, gray3, cv::COLOR_GRAY2RGB);
  x = x * j.saturation + gray3 * (1.0 - j.saturation);
  cv::min(cv::max(x, 0.0), 1.0, x);
  cv::Mat hsv;
  cv::cvtColor(x, hsv, cv::COLOR_RGB2HSV);  // H in degrees
  for (int v = 0; v < hsv.rows; ++v) {
    auto* p = hsv.ptr<cv::Vec3f>(v);
    for (int u = 0; u < hsv.cols; ++u) {
      float h = p[u][0] + j.hue * 360.0f;
      p[u][0] = h < 0 ? h + 360.0f : (h >= 360.0f ? h - 360.0f : h);
    }
  }
  cv::cvtColor(hsv, x, cv::COLOR_HSV2RGB);
  return x;
}

torch::Tensor to_chw(const cv::Mat& rgb) {
  return torch::from_blob(const_cast<uchar*>(rgb.data), {rgb.rows, rgb.cols, 3}, torch::kFloat32)
      .permute({2, 0, 1})
      .clone();
}

}  // namespace

torch::Tensor relative_pose(const torch::Tensor& T_world_target,
                            const torch::Tensor& T_world_source, bool flipped) {
  torch::Tensor T = torch::matmul(torch::inverse(T_world_source.to(torch::kFloat64)),
                                  T_world_target.to(torch::kFloat64));
  if (flipped) {
    const torch::Tensor S = torch::diag(torch::tensor({-1.0, 1.0, 1.0, 1.0}, torch::kFloat64));
    T = torch::matmul(torch::matmul(S, T), S);
  }
  return T.to(torch::kFloat32);
}

std::vector<DataSource> parse_data_sources(const std::string& text,
                                           const std::string& default_split) {
  std::vector<DataSource> out;
  size_t begin = 0;
  while (begin <= text.size()) {
    const size_t comma = std::min(text.find(',', begin), text.size());
    std::string item = text.substr(begin, comma - begin);
    begin = comma + 1;
    auto trim = [](std::string t) {
      t.erase(0, t.find_first_not_of(" \t"));
      t.erase(t.find_last_not_of(" \t") + 1);
      return t;
    };
    item = trim(item);
    if (item.empty()) continue;
    DataSource s;
    if (const size_t eq = item.rfind('='); eq != std::string::npos) {
      const std::string w = trim(item.substr(eq + 1));
      size_t used = 0;
      try {
        s.weight = std::stod(w, &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (used != w.size() || !(s.weight > 0) || !std::isfinite(s.weight))
        throw std::invalid_argument("'" + item + "': the weight after '=' must be a number > 0");
      item = trim(item.substr(0, eq));
    }
    std::string split = default_split;
    if (const size_t hash = item.find('#'); hash != std::string::npos) {
      split = trim(item.substr(hash + 1));
      item = trim(item.substr(0, hash));
    }
    s.root = item;
    s.split_file = fs::path(split).is_absolute() ? split : item + "/" + split;
    out.push_back(s);
  }
  if (out.empty()) throw std::invalid_argument("no dataset given");
  return out;
}

namespace {

// Every frame of an odometry sequence with both neighbours (the poses say how many).
std::vector<kitti::SplitEntry> odometry_entries(const std::string& root, int source) {
  const size_t n = kitti::read_poses(root + "/poses.txt").size();
  std::vector<kitti::SplitEntry> out;
  for (size_t i = 1; i + 1 < n; ++i) {
    kitti::SplitEntry e;
    e.folder = ".";
    e.frame = int(i);
    e.source = source;
    out.push_back(e);
  }
  if (out.empty()) throw std::runtime_error(root + "/poses.txt: fewer than 3 frames");
  return out;
}

}  // namespace

KittiDataset::KittiDataset(const DatasetConfig& config) : config_(config) {
  sources_ = config.sources;
  if (sources_.empty()) sources_.push_back({config.root, config.split_file, 0});
  std::vector<std::vector<kitti::SplitEntry>> lists;
  double weights = 0;
  for (size_t i = 0; i < sources_.size(); ++i) {
    layouts_.push_back(kitti::detect_layout(sources_[i].root));
    std::vector<kitti::SplitEntry> list = layouts_.back() == kitti::DataLayout::kOdometry
                                              ? odometry_entries(sources_[i].root, int(i))
                                              : kitti::read_split(sources_[i].split_file);
    for (auto& e : list) e.source = int(i);
    lists.push_back(std::move(list));
    weights += sources_[i].weight;
  }
  // With weights: the epoch is the smallest in which every source has its share and
  // none is cut; a source's snippets repeat in order to fill its share.
  double epoch = 0;
  for (size_t i = 0; i < lists.size() && weights > 0; ++i) {
    if (!(sources_[i].weight > 0))
      throw std::invalid_argument(sources_[i].root + ": give every mixed dataset a weight > 0");
    epoch = std::max(epoch, double(lists[i].size()) * weights / sources_[i].weight);
  }
  for (size_t i = 0; i < lists.size(); ++i) {
    const size_t count =
        weights > 0 ? size_t(std::llround(epoch * sources_[i].weight / weights)) : lists[i].size();
    for (size_t k = 0; k < std::max(count, lists[i].size()); ++k)
      entries_.push_back(lists[i][k % lists[i].size()]);
  }
}

std::vector<size_t> KittiDataset::source_counts() const {
  std::vector<size_t> n(sources_.size(), 0);
  for (const auto& e : entries_) ++n.at(size_t(e.source));
  return n;
}

std::string KittiDataset::image_path(const kitti::SplitEntry& e, int frame) const {
  char name[32];
  if (layout(e.source) == kitti::DataLayout::kOdometry) {
    std::snprintf(name, sizeof(name), "%06d.png", frame);
    return root_of(e) + "/image_0/" + name;
  }
  std::snprintf(name, sizeof(name), "%010d.png", frame);
  return root_of(e) + "/" + e.folder + (e.side == 'r' ? "/image_03/data/" : "/image_02/data/") +
         name;
}

torch::Tensor KittiDataset::normalised_intrinsics(const kitti::SplitEntry& e) const {
  const bool odometry = layout(e.source) == kitti::DataLayout::kOdometry;
  const std::string date = odometry ? "." : e.folder.substr(0, e.folder.find('/'));
  const std::string key = std::to_string(e.source) + "/" + date + "/" + e.side;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = intrinsics_.find(key);
    if (it != intrinsics_.end()) return it->second.clone();
  }
  torch::Tensor K;
  if (odometry) {
    const cv::Mat first = cv::imread(image_path(e, e.frame), cv::IMREAD_UNCHANGED);
    if (first.empty()) throw std::runtime_error(image_path(e, e.frame) + ": cannot read image");
    K = kitti::read_odometry_intrinsics(root_of(e) + "/calib.txt", first.cols, first.rows);
  } else {
    K = kitti::read_normalised_intrinsics(root_of(e) + "/" + date + "/calib_cam_to_cam.txt",
                                          e.side);
  }
  std::lock_guard<std::mutex> lock(mutex_);
  return intrinsics_.emplace(key, K).first->second.clone();
}

Sample KittiDataset::get(size_t index, int epoch) const {
  const kitti::SplitEntry& e = entries_.at(index);
  const Jitter j =
      draw_jitter(config_.seed, epoch, index, config_.augment, config_.gray_probability);
  Sample s;
  s.entry = e;
  for (int f : config_.frame_ids) {
    const std::string path = image_path(e, e.frame + f);
    cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
    if (bgr.empty()) throw std::runtime_error(path + ": cannot read image");
    cv::Mat rgb, small, img;
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
    cv::resize(rgb, small, cv::Size(config_.width, config_.height), 0, 0, cv::INTER_AREA);
    small.convertTo(img, CV_32FC3, 1.0 / 255.0);
    if (j.flip) cv::flip(img, img, 1);
    s.images[f] = to_chw(img);
    if (j.on || j.gray) {
      cv::Mat in = j.on ? apply_jitter(img, j) : img;
      s.inputs[f] = to_chw(j.gray ? to_gray3(in) : in);
    } else {
      s.inputs[f] = s.images[f];
    }
  }
  torch::Tensor Kn = normalised_intrinsics(e);
  Kn[0] *= double(config_.width);
  Kn[1] *= double(config_.height);
  s.K = Kn;
  if (config_.load_poses) {
    const std::vector<torch::Tensor>* drive = nullptr;
    const std::string poses_file = root_of(e) + "/" + e.folder + "/poses.txt";
    {
      std::lock_guard<std::mutex> lock(mutex_);
      const std::string key = std::to_string(e.source) + "/" + e.folder;
      auto it = poses_.find(key);
      if (it == poses_.end()) it = poses_.emplace(key, kitti::read_poses(poses_file)).first;
      drive = &it->second;  // map nodes are stable; entries are never erased
    }
    for (int f : config_.frame_ids) {
      if (f == 0) continue;
      const int a = e.frame, b = e.frame + f;
      if (a < 0 || b < 0 || size_t(std::max(a, b)) >= drive->size()) {
        throw std::runtime_error(poses_file + ": no pose for frame " +
                                 std::to_string(std::max(a, b)) + " (" +
                                 std::to_string(drive->size()) + " poses)");
      }
      s.poses[f] = relative_pose((*drive)[size_t(a)], (*drive)[size_t(b)], j.flip);
    }
  }
  if (config_.ground_truth_stats) {
    char name[32];
    std::snprintf(name, sizeof(name), "%010d.png", e.frame);
    const std::string gt = root_of(e) + "/" + e.folder + "/proj_depth/groundtruth/" +
                           (e.side == 'r' ? "image_03/" : "image_02/") + name;
    const cv::Mat d = fs::exists(gt) ? cv::imread(gt, cv::IMREAD_ANYDEPTH) : cv::Mat();
    if (!d.empty() && d.type() == CV_16U) s.gt_ratio = depth_spread(d);
  }
  return s;
}

DataLoader::DataLoader(const KittiDataset& dataset, int batch_size, int workers, uint64_t seed,
                       bool shuffle, int rank, int world_size)
    : dataset_(dataset),
      batch_size_(batch_size),
      workers_(std::max(1, workers)),
      seed_(seed),
      shuffle_(shuffle),
      rank_(size_t(std::max(0, rank))),
      world_(size_t(std::max(1, world_size))) {
  if (world_size < 1 || rank < 0 || rank >= world_size) {
    throw std::invalid_argument("DataLoader: need 0 <= rank < world size");
  }
  if (batch_size < 1 || dataset.size() < size_t(batch_size) * world_) {
    throw std::invalid_argument("DataLoader: the split has fewer samples than one batch");
  }
}

std::vector<size_t> DataLoader::batch_indices(int epoch, size_t b) const {
  const std::vector<size_t> order = epoch_order(epoch);
  std::vector<size_t> out;
  const size_t first = (b * world_ + rank_) * size_t(batch_size_);
  for (int i = 0; i < batch_size_; ++i) out.push_back(order.at(first + size_t(i)));
  return out;
}

std::vector<size_t> DataLoader::epoch_order(int epoch) const {
  std::vector<size_t> order(dataset_.size());
  std::iota(order.begin(), order.end(), size_t{0});
  if (shuffle_) {  // Fisher-Yates from the shared seed: the same order on every run
    Rng rng(seed_ * 31 + uint64_t(epoch) + 12345);
    for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng.next() % i]);
  }
  return order;
}

TrainBatch DataLoader::load(int epoch, size_t b) const {
  std::vector<Sample> samples;
  TrainBatch batch;
  for (const size_t idx : batch_indices(epoch, b)) {
    samples.push_back(dataset_.get(idx, epoch));
    batch.indices.push_back(idx);
  }
  for (const auto& kv : samples.front().images) {
    std::vector<torch::Tensor> im, in;
    for (const auto& s : samples) {
      im.push_back(s.images.at(kv.first));
      in.push_back(s.inputs.at(kv.first));
    }
    batch.images[kv.first] = torch::stack(im);
    batch.inputs[kv.first] = torch::stack(in);
  }
  std::vector<torch::Tensor> Ks;
  for (const auto& s : samples) Ks.push_back(s.K);
  batch.K = torch::stack(Ks);
  for (const auto& kv : samples.front().poses) {
    std::vector<torch::Tensor> T;
    for (const auto& s : samples) T.push_back(s.poses.at(kv.first));
    batch.poses[kv.first] = torch::stack(T);
  }
  for (const auto& s : samples) batch.gt_ratios.push_back(s.gt_ratio);
  return batch;
}

TrainBatch DataLoader::get(int epoch, size_t b) {
  const size_t per_epoch = batches_per_epoch();
  // Keep `workers` batches in flight, in order.
  for (int k = 0; k < workers_; ++k) {
    int e = epoch;
    size_t bb = b + k;
    while (bb >= per_epoch) {
      bb -= per_epoch;
      ++e;
    }
    const auto key = std::make_pair(e, bb);
    if (!pending_.count(key)) {
      pending_[key] = std::async(std::launch::async, [this, e, bb] { return load(e, bb); }).share();
    }
  }
  const auto key = std::make_pair(epoch, b);
  TrainBatch out = pending_.at(key).get();
  pending_.erase(key);
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
