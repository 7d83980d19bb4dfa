// rcvc_bag_extract: rosbags (sensor_msgs/Image + CameraInfo, optional /tf + /tf_static)
// -> the KITTI raw layout that rcvc_train reads, with poses from TF for known-pose
// training (--pose-source dataset) and a held-out validation split.
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <string>
#include <vector>

#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/ros/bag_extract.h"

namespace cli = rcvc_depth::cli;
using rcvc_depth::ros_layer::BagExtractOptions;
using rcvc_depth::ros_layer::BagExtractSummary;

namespace {

std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop = true; }

void add_options(cli::Parser& p, BagExtractOptions& o) {
  p.text("out", &o.out, "dataset root to create (must not exist) [required]", "DIR")
      .text("image-topic", &o.image_topic, "sensor_msgs/Image topic", "T")
      .text("camera-info-topic", &o.camera_info_topic,
            "CameraInfo topic (default: the image topic's namespace + /camera_info)", "T")
      .text("fixed-frame", &o.fixed_frame, "TF frame the camera poses are given in", "F")
      .text("camera-frame", &o.camera_frame,
            "the camera's TF frame (default: each image's header.frame_id)", "F")
      .flag("no-tf", &o.use_tf, "ignore /tf: no poses.txt (train with --pose-source posenet)",
            false)
      .flag("skip-missing-tf", &o.skip_missing_tf, "drop frames without a transform instead of stopping")
      .number("every", &o.every, "keep every N-th image")
      .number("start", &o.start, "skip the first S seconds after the first image", "S")
      .number("end", &o.end, "stop S seconds after the first image (-1: the end)", "S")
      .number("min-distance", &o.min_distance,
              "skip frames until the camera moved M metres (stationary frames teach nothing; "
              "needs TF)",
              "M")
      .number("gap", &o.gap, "a pause over S seconds starts a new drive (0: 3x the median period)",
              "S")
      .number("val-fraction", &o.val_fraction,
              "last share of each drive held out as splits/<split>/val_files.txt", "F")
      .flag("no-rectify", &o.rectify, "refuse distorted cameras instead of rectifying them", false)
      .text("date", &o.date, "date folder name YYYY_MM_DD (default: the first image's UTC date)", "D")
      .text("split", &o.split, "split folder under splits/", "NAME")
      .positional("BAG", &o.bags);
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
  cli::Parser cli("rcvc_bag_extract", "--out DIR [options] BAG [BAG ...]",
                  "rosbags (Image + CameraInfo, optional /tf + /tf_static) -> the KITTI raw layout "
                  "rcvc_train reads.");
  add_options(cli, o);
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  if (o.out.empty()) return cli.usage_error("--out is required");
  if (o.bags.empty()) return cli.usage_error("no bag given");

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
