// rcvc_bag_extract: rosbags (sensor_msgs/Image + CameraInfo, optional /tf + /tf_static)
// -> the KITTI raw layout that rcvc_train reads, with poses from TF for known-pose
// training (--pose-source dataset) and a held-out validation split.
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/ros/bag_extract.h"

using rcvc_depth::ros_layer::BagExtractOptions;
using rcvc_depth::ros_layer::BagExtractSummary;

namespace {

std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop = true; }

struct Option {
  std::string name, value_name, help;
  std::function<void(const std::string&)> set;  // flags get ""
};

std::vector<Option> options(BagExtractOptions& o) {
  auto str = [](std::string* p) { return [p](const std::string& v) { *p = v; }; };
  auto num = [](auto* p, const std::string& name) {
    return [p, name](const std::string& v) {
      std::istringstream is(v);
      if (!(is >> *p) || !is.eof())
        throw std::invalid_argument("--" + name + ": not a number: '" + v + "'");
    };
  };
  return {
      {"out", "DIR", "dataset root to create (must not exist) [required]", str(&o.out)},
      {"image-topic", "T", "sensor_msgs/Image topic (default " + o.image_topic + ")",
       str(&o.image_topic)},
      {"camera-info-topic", "T", "CameraInfo topic (default: the image topic's namespace + /camera_info)",
       str(&o.camera_info_topic)},
      {"fixed-frame", "F", "TF frame the camera poses are given in (default " + o.fixed_frame + ")",
       str(&o.fixed_frame)},
      {"camera-frame", "F", "the camera's TF frame (default: each image's header.frame_id)",
       str(&o.camera_frame)},
      {"no-tf", "", "ignore /tf: no poses.txt (train with --pose-source posenet)",
       [&o](const std::string&) { o.use_tf = false; }},
      {"skip-missing-tf", "", "drop frames without a transform instead of stopping",
       [&o](const std::string&) { o.skip_missing_tf = true; }},
      {"every", "N", "keep every N-th image (default 1)", num(&o.every, "every")},
      {"start", "S", "skip the first S seconds after the first image", num(&o.start, "start")},
      {"end", "S", "stop S seconds after the first image (default: the end)", num(&o.end, "end")},
      {"min-distance", "M",
       "skip frames until the camera moved M metres (stationary frames teach nothing; needs TF)",
       num(&o.min_distance, "min-distance")},
      {"gap", "S", "a pause over S seconds starts a new drive (default: 3x the median period)",
       num(&o.gap, "gap")},
      {"val-fraction", "F", "last share of each drive held out as splits/<split>/val_files.txt (default 0.1)",
       num(&o.val_fraction, "val-fraction")},
      {"no-rectify", "", "refuse distorted cameras instead of rectifying them",
       [&o](const std::string&) { o.rectify = false; }},
      {"date", "D", "date folder name YYYY_MM_DD (default: the first image's UTC date)",
       str(&o.date)},
      {"split", "NAME", "split folder under splits/ (default " + o.split + ")", str(&o.split)},
  };
}

void usage(const std::vector<Option>& opts) {
  std::printf("usage: rcvc_bag_extract --out DIR [options] BAG [BAG ...]\n");
  for (const auto& op : opts) {
    const std::string left = "--" + op.name + (op.value_name.empty() ? "" : " " + op.value_name);
    std::printf("  %-24s %s\n", left.c_str(), op.help.c_str());
  }
}

void progress_bar(size_t done, size_t total) {
  static auto last = std::chrono::steady_clock::time_point();
  const auto now = std::chrono::steady_clock::now();
  if (done != total && now - last < std::chrono::milliseconds(100)) return;
  last = now;
  const int width = 40, filled = int(width * done / std::max<size_t>(total, 1));
  std::fprintf(stderr, "\r[%s%s] %3d%% %zu/%zu images", std::string(filled, '#').c_str(),
               std::string(width - filled, ' ').c_str(), int(100 * done / std::max<size_t>(total, 1)),
               done, total);
  if (done == total) std::fprintf(stderr, "\n");
}

}  // namespace

int main(int argc, char** argv) {
  BagExtractOptions o;
  const std::vector<Option> opts = options(o);
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--help" || a == "-h") {
        usage(opts);
        return 0;
      }
      if (a.rfind("--", 0) != 0) {
        o.bags.push_back(a);
        continue;
      }
      const std::string name = a.substr(2);
      const Option* op = nullptr;
      for (const auto& x : opts) op = x.name == name ? &x : op;
      if (!op) throw std::invalid_argument("unknown option --" + name);
      if (op->value_name.empty()) {
        op->set("");
      } else {
        if (i + 1 >= argc) throw std::invalid_argument("--" + name + " needs a value");
        op->set(argv[++i]);
      }
    }
    if (o.out.empty()) throw std::invalid_argument("--out is required");
    if (o.bags.empty()) throw std::invalid_argument("no bag given");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_bag_extract: %s (--help lists the options)\n", e.what());
    return 2;
  }

  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  o.stop = &g_stop;
  if (::isatty(::fileno(stderr))) o.progress = progress_bar;
  try {
    const auto t0 = std::chrono::steady_clock::now();
    const BagExtractSummary s = rcvc_depth::ros_layer::extract_bags(o);
    const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf(
        "rcvc_bag_extract: %zu images read, %zu frames written in %d drive(s) -> %s (%.1f s)\n"
        "  skipped: %zu outside the time range, %zu by --every, %zu closer than --min-distance, "
        "%zu without TF, %zu in drives under 3 frames (new drive after a %.3f s gap)\n"
        "  camera %dx%d fx %.3f fy %.3f cx %.3f cy %.3f%s\n"
        "  poses: %s\n"
        "  splits: %s (%zu snippets), %s (%zu)\n",
        s.images_read, s.frames_written, s.drives, o.out.c_str(), sec, s.outside_range,
        s.not_every, s.too_close, s.no_tf, s.dropped_short_drive_frames, s.gap, s.camera.width,
        s.camera.height, s.camera.fx, s.camera.fy, s.camera.cx, s.camera.cy, s.rectified ? " (rectified from camera_info)" : "",
        s.poses ? ("from TF, " + o.fixed_frame + " -> " + s.camera_frame).c_str()
                : "none (no /tf in the bags, or --no-tf)",
        s.train_split.c_str(), s.train_entries, s.val_split.c_str(), s.val_entries);
    std::printf("  fine-tune: rcvc_train --data %s --split %s --init MODEL.rcvc%s --out OUT\n",
                o.out.c_str(), s.train_split.c_str(),
                s.poses ? " --pose-source dataset" : "");
  } catch (const std::exception& e) {  // BagExtractError: bags, calibration, TF, images
    std::fprintf(stderr, "\nrcvc_bag_extract: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
