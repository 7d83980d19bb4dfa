// rcvc_adapt: online adaptation over a recorded drive, offline. Feeds the frames of a
// KITTI-layout drive folder in order, as the adaptation nodelet sees a camera stream,
// through the nodelet's window builder (core/adapt/window_builder.h: a frame accepted
// every `stride` frames and, with --stride-metres, after that much travel by the drive's
// poses; windows of three successive accepted frames, each frame prepared once) and the
// same OnlineAdapter: the consistency of every window, guarded fine-tuning, and the
// adapted model exported. Each pass restarts the windows (its stamps go back).

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "rcvc_depth/core/adapt/adaptation.h"
#include "rcvc_depth/core/adapt/window_builder.h"
#include "rcvc_depth/core/kitti/drive.h"
#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/dataset.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;
namespace fs = std::filesystem;

namespace {

struct Options {
  AdaptationConfig adapt;
  std::string drive;
  std::string calib;  // default <drive>/../calib_cam_to_cam.txt
  int first = 0, last = -1, stride = 1, passes = 1, threads = 0;
  double stride_metres = 0.0;
  bool gt_poses = false;
  std::string export_path;
};

// The option table; the checks across options are main's.
void add_options(cli::Parser& p, Options* o) {
  AdaptationConfig& a = o->adapt;
  p.text("model", &a.model_path,
         "checkpoint to start from (DepthNet; PoseNet, OffsetNet if present) [required]", "FILE")
      .text("drive", &o->drive,
            "a drive folder: KITTI raw layout (image_02/data/*.png) or an odometry sequence "
            "(image_0/*.png, calib.txt, poses.txt) [required]",
            "DIR")
      .text("calib", &o->calib, "raw layout: calib_cam_to_cam.txt (default DIR/../calib_cam_to_cam.txt)",
            "FILE")
      .custom("frames", "A:B", "frame range, B inclusive", "all",
              [o](const std::string& v) {
                const size_t c = v.find(':');
                if (c == std::string::npos)
                  throw std::invalid_argument("wants A:B, not '" + v + "'");
                o->first = std::stoi(v.substr(0, c));
                o->last = std::stoi(v.substr(c + 1));
              })
      .number("stride", &o->stride,
              "frames between window members: a frame is accepted every S frames (the "
              "adaptation nodelet's stride_frames)",
              "S")
      .number("stride-metres", &o->stride_metres,
              "and after this much travel by DIR/poses.txt (the nodelet's stride_metres; 0: "
              "none)",
              "M")
      .number("passes", &o->passes, "feed the frames P times, as a longer stream", "P")
      .flag("gt-poses", &o->gt_poses,
            "poses from DIR/poses.txt (camera to world) instead of PoseNet")
      .flag("fine-tune", &a.fine_tune, "take optimiser steps (otherwise consistency only)")
      .number("lr", &a.learning_rate, "learning rate")
      .custom("train-parts", "LIST", "comma list of encoder,decoder,pose,offset",
              "encoder,decoder,pose",
              [o](const std::string& v) { o->adapt.train_parts = parse_train_parts(v); })
      .number("steps-per-window", &a.steps_per_window, "optimiser steps per window")
      .number("holdout-every", &a.holdout_every, "every N-th window is held out for the guard")
      .number("guard", &a.guard_threshold, "relative worsening that rolls back")
      .number("drift-limit", &a.drift_limit,
              "roll back an update whose depth on the anchor frames drifts more than this "
              "from the offline model's (mean |log| difference; 0: no limit)")
      .number("anchor-frames", &a.anchor_frames,
              "held-out reference frames kept for the depth guard")
      .text("checkpoint-dir", &a.checkpoint_dir,
            "checkpoints (with --checkpoint-every N steps, and at the end)", "DIR")
      .number("checkpoint-every", &a.checkpoint_every,
              "accepted steps between checkpoints (0: only at the end)")
      .text("export", &o->export_path, "write the adapted DepthNet (fp16) here at the end", "FILE")
      .number("threads", &o->threads, "torch threads (0: all cores)");
}

// The drive's frames, each as the adaptation nodelet's camera callback hands a frame to
// the window builder: stamp 0.1 i, the intrinsics at the image's size, and with --gt-poses
// or --stride-metres its camera pose from poses.txt (a position for the stride, as the
// nodelet's TF; the warps' poses with --gt-poses). A raw-layout drive or an odometry
// sequence (kitti::read_drive, as rcvc_map).
struct Drive {
  kitti::DriveFrames d;
  int last = -1;  // the last frame fed
  std::vector<Eigen::Isometry3d> poses;

  explicit Drive(const Options& opt)
      : d(kitti::read_drive(opt.drive, opt.gt_poses || opt.stride_metres > 0, opt.calib)) {
    const int n = int(d.images.size());
    last = opt.last < 0 ? n - 1 : std::min(opt.last, n - 1);
    if (last - opt.first + 1 < 1 + 2 * opt.stride)
      throw std::runtime_error(opt.drive + ": not enough frames for one window");
    for (const Pose34& p : d.poses) poses.push_back(isometry(p));
  }

  StreamFrame frame(int i) const {
    StreamFrame f;
    f.image = cv::imread(d.images.at(size_t(i)), cv::IMREAD_COLOR);
    if (f.image.empty()) throw std::runtime_error(d.images.at(size_t(i)) + ": cannot read");
    f.order = ColorOrder::kBGR;
    f.width = f.image.cols;
    f.height = f.image.rows;
    const double sx = double(f.width) / d.K.width, sy = double(f.height) / d.K.height;
    f.fx = d.K.fx * sx;
    f.fy = d.K.fy * sy;
    f.cx = d.K.cx * sx;
    f.cy = d.K.cy * sy;
    f.stamp = 0.1 * i;
    if (!poses.empty()) f.pose = [this, i] { return std::optional(poses.at(size_t(i))); };
    f.source = i;  // the frame's number in the drive
    return f;
  }
};

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  Options opt;
  cli::Parser cli("rcvc_adapt", "--model FILE.rcvc --drive DIR [options]",
                  "Online adaptation over a recorded drive, offline: the adaptation nodelet's "
                  "windows and guard.");
  add_options(cli, &opt);
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  if (opt.adapt.model_path.empty() || opt.drive.empty())
    return cli.usage_error("--model and --drive are required");
  if (opt.stride < 1 || opt.passes < 1)
    return cli.usage_error("--stride and --passes must be >= 1");
  try {
    configure_threads(opt.threads);
    const Drive drive(opt);
    const int last = drive.last;
    opt.adapt.use_given_poses = opt.gt_poses;

    OnlineAdapter adapter(opt.adapt);
    std::printf("rcvc_adapt: %s, %dx%d, frames %d..%d stride %d x %d passes, %s, fine-tune %s\n",
                opt.adapt.model_path.c_str(), adapter.card().width, adapter.card().height,
                opt.first, last, opt.stride, opt.passes, opt.gt_poses ? "true poses" : "PoseNet",
                opt.adapt.fine_tune ? "on" : "off");
    WindowBuilder builder({opt.stride, opt.stride_metres});
    std::vector<double> totals, eval_ms, update_ms;
    long windows = 0, updates = 0, rollbacks = 0, held = 0;
    const auto start = std::chrono::steady_clock::now();
    for (int pass = 0; pass < opt.passes; ++pass) {
      for (int i = opt.first; i <= last; ++i) {
        const WindowBuilder::Added added = builder.add(drive.frame(i));
        if (!added.window) continue;
        const WindowResult r = process_window(adapter, *added.window);
        const int t = std::any_cast<int>((*added.window)[1].source());
        ++windows;
        totals.push_back(r.terms.total.item<double>());
        eval_ms.push_back(r.eval_ms);
        if (r.updated || r.rolled_back) update_ms.push_back(r.update_ms);
        updates += r.updated;
        rollbacks += r.rolled_back;
        held += r.held_out;
        if (!r.checkpoint.empty())  // scripts/adaptation_curve.sh reads these lines
          std::printf("checkpoint %s after window %ld (pass %d, frame %d) at %.1f s\n",
                      r.checkpoint.c_str(), windows, pass, t,
                      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
                          .count());
        if (r.rolled_back || windows % 20 == 0)
          std::printf("window %ld (pass %d, frame %d): total %.5f vda %.5f step %ld%s%s\n", windows,
                      pass, t, totals.back(), r.terms.vda.item<double>(), long(r.step),
                      r.rolled_back ? " " : "", r.rolled_back ? r.note.c_str() : "");
        std::fflush(stdout);
      }
    }
    if (windows == 0) throw std::runtime_error("no window formed (see --stride-metres)");
    const size_t n = totals.size(), k = std::max<size_t>(1, n / 10);
    const double first = std::accumulate(totals.begin(), totals.begin() + k, 0.0) / k;
    const double final = std::accumulate(totals.end() - k, totals.end(), 0.0) / k;
    std::printf(
        "rcvc_adapt: %ld windows (%ld held out), %ld updates kept, %ld rolled back, step %ld; "
        "consistency first %zu windows %.5f, last %zu %.5f; median ms: consistency %.0f, "
        "update %.0f; depth drift %.4f (%zu anchors)\n",
        windows, held, updates, rollbacks, long(adapter.step()), k, first, k, final,
        median(eval_ms), median(update_ms), adapter.drift(), adapter.anchors());
    if (!opt.adapt.checkpoint_dir.empty())
      std::printf("rcvc_adapt: checkpoint %s\n", adapter.save_checkpoint().c_str());
    if (!opt.export_path.empty()) {
      adapter.trainer().depth().save(opt.export_path, true);
      std::printf("rcvc_adapt: exported %s\n", opt.export_path.c_str());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_adapt: %s\n", e.what());
    return 1;
  }
  return 0;
}
