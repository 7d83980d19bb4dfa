#include "rcvc_depth/core/dataset.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

#include "rcvc_depth/core/metrics.h"
#include "rcvc_depth/core/synth/rng.h"

namespace rcvc_depth {
namespace core {
namespace {

using synth::Rng;

struct Jitter {
  bool on = false, flip = false;
  float brightness = 1, contrast = 1, saturation = 1, hue = 0;
};

// Monodepth2: ColorJitter(0.2, 0.2, 0.2, 0.1) with probability 0.5, flip with 0.5.
Jitter draw_jitter(uint64_t seed, int epoch, size_t index, bool augment) {
  Jitter j;
  if (!augment) return j;
  Rng rng(seed * 1000003ull + uint64_t(epoch) * 7919ull + index * 104729ull + 1);
  j.flip = rng.chance(0.5);
  j.on = rng.chance(0.5);
  j.brightness = float(rng.uniform(0.8, 1.2));
  j.contrast = float(rng.uniform(0.8, 1.2));
  j.saturation = float(rng.uniform(0.8, 1.2));
  j.hue = float(rng.uniform(-0.1, 0.1));
  return j;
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

// Calls fn(line_stream, line, line_number) for every non-blank line of a text file;
// `what` names the file's kind in the error when it cannot be opened.
template <typename Fn>
void for_each_line(const std::string& path, const std::string& what, Fn fn) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open " + what);
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    std::istringstream is(line);
    fn(is, line, n);
  }
}

}  // namespace

std::vector<SplitEntry> read_split(const std::string& path) {
  std::vector<SplitEntry> out;
  for_each_line(path, "split file", [&](std::istringstream& is, const std::string& line, int n) {
    SplitEntry e;
    std::string side;
    if (!(is >> e.folder >> e.frame >> side) || (side != "l" && side != "r")) {
      throw std::runtime_error(path + ":" + std::to_string(n) +
                               ": expected '<folder> <frame> <l|r> [tag]', got '" + line + "'");
    }
    e.side = side[0];
    is >> e.tag;
    out.push_back(e);
  });
  if (out.empty()) throw std::runtime_error(path + ": split file lists no frames");
  return out;
}

torch::Tensor read_normalised_intrinsics(const std::string& calib_file, char side) {
  std::ifstream in(calib_file);
  if (!in) throw std::runtime_error(calib_file + ": cannot open calibration file");
  const std::string cam = side == 'r' ? "03" : "02";
  std::string line;
  std::vector<double> P, S;
  while (std::getline(in, line)) {
    auto values = [&](size_t skip) {
      std::istringstream is(line.substr(skip));
      std::vector<double> v;
      double x;
      while (is >> x) v.push_back(x);
      return v;
    };
    if (line.rfind("P_rect_" + cam + ":", 0) == 0) P = values(10);
    if (line.rfind("S_rect_" + cam + ":", 0) == 0) S = values(10);
  }
  if (P.size() != 12 || S.size() != 2 || S[0] <= 0 || S[1] <= 0) {
    throw std::runtime_error(calib_file + ": no valid P_rect_" + cam + " / S_rect_" + cam);
  }
  torch::Tensor K = torch::eye(4);
  K[0][0] = P[0] / S[0];
  K[0][2] = P[2] / S[0];
  K[1][1] = P[5] / S[1];
  K[1][2] = P[6] / S[1];
  return K;
}

std::vector<torch::Tensor> read_poses(const std::string& path) {
  std::vector<torch::Tensor> out;
  for_each_line(
      path, "poses file (known poses need it)",
      [&](std::istringstream& is, const std::string&, int n) {
        torch::Tensor T = torch::eye(4, torch::kFloat64);
        auto a = T.accessor<double, 2>();
        for (int r = 0; r < 3; ++r) {
          for (int c = 0; c < 4; ++c) {
            if (!(is >> a[r][c]) || !std::isfinite(a[r][c])) {
              throw std::runtime_error(path + ":" + std::to_string(n) +
                                       ": expected 12 finite numbers (a 3x4 camera-to-world pose)");
            }
          }
        }
        out.push_back(T);
      });
  if (out.empty()) throw std::runtime_error(path + ": poses file lists no pose");
  return out;
}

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

KittiDataset::KittiDataset(const DatasetConfig& config)
    : config_(config), entries_(read_split(config.split_file)) {}

std::string KittiDataset::image_path(const SplitEntry& e, int frame) const {
  char name[32];
  std::snprintf(name, sizeof(name), "%010d.png", frame);
  return config_.root + "/" + e.folder + (e.side == 'r' ? "/image_03/data/" : "/image_02/data/") +
         name;
}

Sample KittiDataset::get(size_t index, int epoch) const {
  const SplitEntry& e = entries_.at(index);
  const Jitter j = draw_jitter(config_.seed, epoch, index, config_.augment);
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
    s.inputs[f] = j.on ? to_chw(apply_jitter(img, j)) : s.images[f];
  }
  const std::string date = e.folder.substr(0, e.folder.find('/'));
  torch::Tensor Kn;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = intrinsics_.find(date);
    if (it == intrinsics_.end()) {
      it = intrinsics_
               .emplace(date, read_normalised_intrinsics(
                                  config_.root + "/" + date + "/calib_cam_to_cam.txt", e.side))
               .first;
    }
    Kn = it->second.clone();
  }
  Kn[0] *= double(config_.width);
  Kn[1] *= double(config_.height);
  s.K = Kn;
  if (config_.load_poses) {
    const std::vector<torch::Tensor>* drive = nullptr;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto it = poses_.find(e.folder);
      if (it == poses_.end())
        it = poses_.emplace(e.folder, read_poses(config_.root + "/" + e.folder + "/poses.txt"))
                 .first;
      drive = &it->second;  // map nodes are stable; entries are never erased
    }
    for (int f : config_.frame_ids) {
      if (f == 0) continue;
      const int a = e.frame, b = e.frame + f;
      if (a < 0 || b < 0 || size_t(std::max(a, b)) >= drive->size()) {
        throw std::runtime_error(config_.root + "/" + e.folder + "/poses.txt: no pose for frame " +
                                 std::to_string(std::max(a, b)) + " (" +
                                 std::to_string(drive->size()) + " poses)");
      }
      s.poses[f] = relative_pose((*drive)[size_t(a)], (*drive)[size_t(b)], j.flip);
    }
  }
  if (config_.ground_truth_stats) {
    char name[32];
    std::snprintf(name, sizeof(name), "%010d.png", e.frame);
    const std::string gt = config_.root + "/" + e.folder + "/proj_depth/groundtruth/" +
                           (e.side == 'r' ? "image_03/" : "image_02/") + name;
    const cv::Mat d = cv::imread(gt, cv::IMREAD_ANYDEPTH);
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
