// Depth evaluation of a model (or a constant depth) over a split, as rcvc_eval runs it:
// Monodepth2's seven metrics for all frames and the motion / static subsets, against
// ground truth from depth PNGs, raw KITTI Velodyne scans or a KITTI object folder; the
// sigmoid's saturation, the median-scaling ratios, optionally the nodelet's camera-height
// scale on every frame. A Markdown table on stdout, and a JSON file.
#pragma once

#include <string>

namespace rcvc_depth {
namespace core {

struct DepthEvalConfig {
  std::string model_path;  // empty with `constant`
  bool constant = false;   // a constant-depth predictor instead (a floor to beat)
  std::string root, split = "splits/synthetic/test_files.txt";
  std::string gt_kind = "png";         // png | velodyne | kitti-object
  std::string median = "auto";         // auto (on unless the card says metric) | on | off
  std::string crop = "auto";           // auto (Garg for >= 1000 px wide ground truth) | garg | none
  std::string protocol = "plain";      // plain | eigen | kitti-depth
  std::string preprocess = "default";  // default | monodepth2
  std::string json_path, save_dir;     // optional outputs
  double scale = 1.0;                  // fixed factor on predictions before scaling
  double camera_height = 0.0;          // > 0: the camera-height scale on every frame
  bool per_frame = false;              // also print every frame's abs_rel and a1
};

// Throws std::exception (a missing or bad file named) on failure.
void run_depth_evaluation(const DepthEvalConfig& config);

// --poses: PoseNet (of a checkpoint written with --export-all) on the pair (frame, frame + 1)
// of every split entry, against the drive's poses.txt, beside a guess that knows no image.
void evaluate_poses(const std::string& model_path, const std::string& root,
                    const std::string& split_file, const std::string& json_path);

}  // namespace core
}  // namespace rcvc_depth
