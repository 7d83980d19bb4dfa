// map_drive: a recorded drive's depth clouds fused into an OctoMap, beside its true depth's.
#include "rcvc_depth/core/mapping/drive_map.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/kitti/files.h"

namespace rcvc_depth {
namespace core {

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

DriveMaps map_drive(const kitti::DriveFrames& drive, std::shared_ptr<DepthModel> model,
                    const DriveMapConfig& config) {
  DriveMaps out{OccupancyMap(config.map), std::nullopt, std::nullopt};
  std::unique_ptr<DepthPipeline> pipeline;
  if (model) {
    pipeline = std::make_unique<DepthPipeline>(model, ScaleMode::kNone);
    if (!drive.truth.empty()) out.truth.emplace(config.map);
  }
  DepthSettings settings = config.depth;
  settings.cloud_colors = false;
  const int stride = std::max(1, config.stride);
  const int n = int(drive.images.size());
  const int last = config.frames > 0 ? std::min(n, config.first + config.frames * stride) : n;
  double infer_ms = 0, fuse_ms = 0;
  for (int i = std::max(0, config.first); i < last; i += stride) {
    const cv::Mat image = cv::imread(drive.images[size_t(i)], cv::IMREAD_COLOR);
    if (image.empty()) throw std::runtime_error(drive.images[size_t(i)] + ": cannot read image");
    cv::Mat truth;
    if (!drive.truth.empty()) {
      truth = kitti::kitti_png_to_depth(cv::imread(drive.truth[size_t(i)], cv::IMREAD_ANYDEPTH));
    }
    DepthFrame frame;
    if (pipeline) {
      auto t0 = std::chrono::steady_clock::now();
      frame = pipeline->run(image, ColorOrder::kBGR, drive.K, settings);
      if (!frame.metric) {
        throw std::runtime_error("rcvc_map needs depth in metres: " + frame.withheld);
      }
      DepthPipeline::cloud(frame, settings);
      infer_ms += ms_since(t0);
    } else {  // the true depth as the pipeline would publish it, at the camera's size
      if (truth.empty()) throw std::runtime_error(drive.folder + ": no true depth to map");
      frame.K = drive.K;
      frame.depth = truth;
      DepthPipeline::cloud(frame, settings);
    }
    auto t0 = std::chrono::steady_clock::now();
    out.points += out.predicted.insert(frame.points, drive.poses[size_t(i)]);
    fuse_ms += ms_since(t0);
    ++out.clouds;
    if (out.truth) {
      // The true depth on the predicted depth's pixels (nearest: no depth mixed across an
      // edge), through the same back-projection, range and decimation; no edge filter.
      cv::Mat sized;
      cv::resize(truth, sized, frame.depth.size(), 0, 0, cv::INTER_NEAREST);
      invalidate_out_of_range(sized, 0.0, 0.0);
      DepthSettings plain = settings;
      plain.edge_threshold = 0;
      DepthFrame t;
      t.K = frame.K;
      t.depth = sized;
      DepthPipeline::cloud(t, plain);
      out.truth->insert(t.points, drive.poses[size_t(i)]);
    }
  }
  if (out.clouds > 0) {
    out.infer_ms = infer_ms / double(out.clouds);
    out.fuse_ms = fuse_ms / double(out.clouds);
  }
  if (out.truth) out.comparison = compare_maps(out.predicted, *out.truth, config.tolerance);
  return out;
}

std::vector<std::pair<std::string, double>> figures(const MapComparison& m) {
  return {{"predicted_occupied", double(m.predicted_occupied)},
          {"true_occupied", double(m.true_occupied)},
          {"occupied_precision", m.occupied_precision},
          {"occupied_recall", m.occupied_recall},
          {"predicted_free", double(m.predicted_free)},
          {"true_free", double(m.true_free)},
          {"free_precision", m.free_precision},
          {"free_recall", m.free_recall},
          {"median_distance", m.median_distance},
          {"p90_distance", m.p90_distance},
          {"tolerance", m.tolerance},
          {"occupied_precision_within", m.occupied_precision_within},
          {"occupied_recall_within", m.occupied_recall_within}};
}

std::string describe(const MapComparison& m) {
  std::string out;
  char line[128];
  for (const auto& [name, value] : figures(m)) {
    std::snprintf(line, sizeof(line), "%s: %.6g\n", name.c_str(), value);
    out += line;
  }
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
