// rcvc_infer: depth for image files or folders, like Monodepth2's test_simple: a colour
// view of inverse depth, a 16-bit depth PNG (KITTI convention, metres x 256) or .npy,
// and optionally a PLY point cloud.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/tools/cli.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;
namespace fs = std::filesystem;

namespace {

void write_npy(const std::string& path, const cv::Mat& depth) {
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" +
                       std::to_string(depth.rows) + ", " + std::to_string(depth.cols) + "), }";
  while ((10 + header.size() + 1) % 64) header += ' ';
  header += '\n';
  std::string bytes = "\x93NUMPY";
  bytes += '\x01';
  bytes += '\x00';
  const uint16_t len = static_cast<uint16_t>(header.size());
  bytes.append(reinterpret_cast<const char*>(&len), 2);
  bytes += header;
  const cv::Mat c = depth.isContinuous() ? depth : depth.clone();
  bytes.append(reinterpret_cast<const char*>(c.data), c.total() * sizeof(float));
  kitti::write_text_atomic(path, bytes);
}

void write_ply(const std::string& path, const cv::Mat& depth, const cv::Mat& bgr, double fx,
               double fy, double cx, double cy, double max_depth) {
  std::string body;
  size_t n = 0;
  for (int v = 0; v < depth.rows; ++v) {
    for (int u = 0; u < depth.cols; ++u) {
      const float z = depth.at<float>(v, u);
      if (!(z > 0) || z > max_depth) continue;
      const float p[3] = {float((u - cx) / fx * z), float((v - cy) / fy * z), z};
      const cv::Vec3b c = bgr.at<cv::Vec3b>(v, u);
      const uint8_t rgb[3] = {c[2], c[1], c[0]};
      body.append(reinterpret_cast<const char*>(p), sizeof(p));
      body.append(reinterpret_cast<const char*>(rgb), 3);
      ++n;
    }
  }
  const std::string header =
      "ply\nformat binary_little_endian 1.0\nelement vertex " + std::to_string(n) +
      "\nproperty float x\nproperty float y\nproperty float z\n"
      "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  kitti::write_text_atomic(path, header + body);
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  std::string model_path, out_dir, preprocess = "default";
  std::vector<std::string> inputs;
  bool npy = false, ply = false;
  double fx = 0, fy = 0, cx = -1, cy = -1, max_depth = 80;
  int threads = 0;
  cli::Parser cli("rcvc_infer", "--model FILE.rcvc [options] IMAGE|FOLDER ...",
                  "Depth for image files or folders: a colour view, a 16-bit depth PNG (metres x "
                  "256),\noptionally .npy and a PLY cloud.");
  cli.text("model", &model_path, "checkpoint to run [required]", "FILE")
      .text("out", &out_dir, "where to write (default: next to each image)", "DIR")
      .flag("npy", &npy, "also write <name>_depth.npy (float32 metres, H x W)")
      .flag("ply", &ply, "also write <name>.ply (coloured points)")
      .number(
          "fx", &fx,
          "intrinsics in pixels of the input image for --ply and a model card's focal_reference "
          "(0: KITTI's 0.58 W)",
          "F")
      .number("fy", &fy, "(0: KITTI's 1.92 H)", "F")
      .number("cx", &cx, "(-1: the image centre)", "C")
      .number("cy", &cy, "(-1: the image centre)", "C")
      .number("max-depth", &max_depth, "PLY points beyond this many metres are left out", "D")
      .choice("preprocess", &preprocess, {"default", "monodepth2"},
              "how images reach the model's size: default (to float, OpenCV area / linear resize: "
              "faster) or monodepth2 (Monodepth2's test_simple for parity with it: 8-bit RGB, "
              "Pillow's LANCZOS resize byte for byte, / 255)")
      .number("threads", &threads, "torch threads (0: all cores)")
      .positional("IMAGE|FOLDER", &inputs)
      .epilog(
          "Depth is the model's: relative for mono-trained models (model card 'metric: false').");
  try {
    if (!cli.parse_or_throw(argc, argv)) return 0;
    if (model_path.empty() || inputs.empty())
      throw std::invalid_argument("need --model and an input");
  } catch (const std::exception& e) {
    return cli.usage_error(e.what());
  }
  try {
    configure_threads(threads);
    DepthModel model = DepthModel::load(model_path);
    model.set_resize_mode(parse_resize(preprocess));
    std::vector<fs::path> files;
    for (const auto& in : inputs) {
      if (fs::is_directory(in)) {
        for (const auto& e : fs::directory_iterator(in)) {
          const std::string ext = e.path().extension().string();
          if (ext == ".png" || ext == ".jpg" || ext == ".jpeg") files.push_back(e.path());
        }
      } else {
        files.push_back(in);
      }
    }
    std::sort(files.begin(), files.end());
    if (!out_dir.empty()) fs::create_directories(out_dir);
    for (const auto& f : files) {
      if (f.stem().string().find("_disp") != std::string::npos) continue;  // our own outputs
      const cv::Mat bgr = cv::imread(f.string(), cv::IMREAD_COLOR);
      if (bgr.empty()) throw std::runtime_error(f.string() + ": cannot read image");
      const DepthOutput out = model.infer(bgr, ColorOrder::kBGR, true);
      cv::Mat depth = tensor_to_mat(out.depth[0][0]);
      // A model trained for a reference focal length: the depth for this camera's fx / width
      // (--fx, else KITTI's 0.58).
      depth *= focal_depth_factor(fx > 0 ? fx : 0.58 * bgr.cols, double(bgr.cols),
                                  model.card().focal_reference);
      const fs::path base = (out_dir.empty() ? f.parent_path() : fs::path(out_dir)) / f.stem();
      const cv::Mat colour = colorize_inverse_depth(depth, 0, 0, true);  // the nodelet's view
      kitti::write_png_atomic(base.string() + "_disp.png", colour);
      kitti::write_png_atomic(base.string() + "_depth.png", kitti::depth_to_kitti_png(depth));
      if (npy) write_npy(base.string() + "_depth.npy", depth);
      if (ply) {
        write_ply(base.string() + ".ply", depth, bgr, fx > 0 ? fx : 0.58 * bgr.cols,
                  fy > 0 ? fy : 1.92 * bgr.rows, cx >= 0 ? cx : 0.5 * bgr.cols,
                  cy >= 0 ? cy : 0.5 * bgr.rows, max_depth);
      }
      double lo = 0, hi = 0;
      cv::minMaxLoc(depth, &lo, &hi);
      std::printf("%s -> %s_disp.png, _depth.png%s%s (depth %.3g..%.3g %s)\n", f.string().c_str(),
                  base.string().c_str(), npy ? ", _depth.npy" : "", ply ? ", .ply" : "", lo, hi,
                  model.card().metric ? "m" : "relative units");
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_infer: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
