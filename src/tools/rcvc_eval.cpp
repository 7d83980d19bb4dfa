// rcvc_eval: the field's seven depth metrics over a split, as Monodepth2 computes them,
// for all frames and for the motion / static subsets (core/eval/depth_evaluation.h), or
// PoseNet's poses against the drive's (--poses). Markdown table on stdout, JSON file.
#include <cstdio>
#include <filesystem>
#include <string>

#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/core/eval/depth_evaluation.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;
namespace fs = std::filesystem;

int main(int argc, char** argv) {
  prepare_process(argv);
  DepthEvalConfig c;
  int threads = 0;
  bool poses = false;
  cli::Parser cli(
      "rcvc_eval", "(--model FILE.rcvc | --constant) --data ROOT [options]",
      "The seven depth metrics over a split, as Monodepth2 computes them (all / motion / "
      "static).");
  cli.text("model", &c.model_path, "checkpoint to evaluate", "FILE")
      .flag("constant", &c.constant, "score a constant-depth predictor instead (a floor to beat)")
      .text("data", &c.root, "dataset root in KITTI raw layout [required]", "ROOT")
      .text("split", &c.split, "split list, relative to ROOT or absolute", "FILE")
      .choice("gt", &c.gt_kind, {"png", "velodyne", "kitti-object"},
              "ground truth: proj_depth/groundtruth PNGs (ours, KITTI depth), Velodyne scans "
              "projected through the raw calibration, or a KITTI object folder as ROOT (image_2/, "
              "velodyne/, calib/: every image, no split)")
      .flag("per-frame", &c.per_frame, "also print abs_rel and a1 of every frame")
      .choice("median-scaling", &c.median, {"auto", "on", "off"},
              "auto: on unless the model card says metric")
      .number("scale", &c.scale, "fixed factor on predictions before scaling", "S")
      .choice("crop", &c.crop, {"auto", "garg", "none"},
              "auto: Garg crop for KITTI-size (>= 1000 px wide) ground truth")
      .number("camera-height", &c.camera_height,
              "also run the nodelet's scale_mode camera_height (camera H m above the road, default "
              "ground-fit settings) on every frame's depth: fits accepted and the scale against "
              "the true one (0: off)",
              "H")
      .choice("protocol", &c.protocol, {"plain", "eigen", "kitti-depth"},
              "which pixels count, by Monodepth2's rules: eigen (gt in 1e-3..80 m, Garg crop on "
              "every frame), kitti-depth (its other splits: gt > 0, no crop), plain (gt in "
              "1e-3..80 m, --crop)")
      .choice("preprocess", &c.preprocess, {"default", "monodepth2"},
              "how images reach the model's size: default (to float, OpenCV area / linear resize: "
              "faster) or monodepth2 (Monodepth2's test_simple for parity with it: 8-bit RGB, "
              "Pillow's LANCZOS resize byte for byte, / 255)")
      .text("json", &c.json_path, "write the results as JSON", "FILE")
      .text("save-images", &c.save_dir, "write colour depth next to each input image", "DIR")
      .number("threads", &threads, "torch threads (0: all cores)")
      .flag("poses", &poses,
            "instead of depth: PoseNet's motion from each split frame to the next against the "
            "drive's poses.txt (rotation error in degrees, translation error in metres, beside a "
            "constant-motion guess)");
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  try {
    if (c.root.empty() || (c.model_path.empty() && !c.constant)) {
      throw std::invalid_argument("need --data and --model (or --constant)");
    }
    if (poses && (c.constant || c.model_path.empty()))
      throw std::invalid_argument("--poses needs --model (a checkpoint with PoseNet)");
    if (poses && c.preprocess != "default")
      throw std::invalid_argument("--preprocess applies to the depth inference, not to --poses");
    if (c.protocol != "plain" && c.crop != "auto")
      throw std::invalid_argument("--crop is --protocol plain's; " + c.protocol + " sets its own");
  } catch (const std::exception& e) {
    return cli.usage_error(e.what());
  }
  try {
    configure_threads(threads);
    if (poses) {
      const std::string split_file =
          fs::path(c.split).is_absolute() ? c.split : c.root + "/" + c.split;
      evaluate_poses(c.model_path, c.root, split_file, c.json_path);
    } else {
      run_depth_evaluation(c);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_eval: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
