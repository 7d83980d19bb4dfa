// rcvc_info: what this build has. With a checkpoint, prints its model card and runs it
// on an image; without one, times the untrained default architecture.
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/tools/cli.h"

using rcvc_depth::core::ColorOrder;
using rcvc_depth::core::DepthModel;
using rcvc_depth::core::ModelCard;

int main(int argc, char** argv) {
  rcvc_depth::core::prepare_process(argv);
  std::string model_path, image_path;
  int threads = 0;
  rcvc_depth::cli::Parser cli("rcvc_info", "[--model FILE.rcvc] [--image FILE] [--threads N]",
                              "What this build has; with a model, its card and a timed run.");
  cli.text("model", &model_path, "checkpoint to describe and run (none: untrained R18 timing)",
           "FILE")
      .text("image", &image_path, "image to run on (none: a mid-gray image)", "FILE")
      .number("threads", &threads, "torch intra-op threads (0: all cores)");
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  const int used = rcvc_depth::core::configure_threads(threads);
  std::printf("rcvc_depth core: LibTorch %s, %d intra-op threads, CUDA %s\n", TORCH_VERSION, used,
              torch::cuda::is_available() ? "available" : "not available");
  try {
    DepthModel model = model_path.empty() ? DepthModel(ModelCard{}) : DepthModel::load(model_path);
    if (model_path.empty()) {
      model.eval();
      model.fold_batch_norm();
      std::printf("model: none given; untrained ResNet-18 DepthNet (timing only)\n");
    } else {
      std::printf("model: %s\n", model_path.c_str());
    }
    const ModelCard& c = model.card();
    std::printf("  ResNet-%d, input %dx%d, depth %.3g..%.3g, %s (scale %.3g), trained on: %s\n",
                c.num_layers, c.width, c.height, c.min_depth, c.max_depth,
                c.metric ? "metric" : "relative", c.depth_scale, c.trained_on.c_str());
    if (c.focal_reference > 0)
      std::printf(
          "  depth for a camera of fx / width %.3g, scaled by each camera's fx / width over it\n",
          c.focal_reference);
    std::printf("  parameters: %.3f M\n", model.num_parameters() / 1e6);

    cv::Mat image = image_path.empty() ? cv::Mat(375, 1242, CV_8UC3, cv::Scalar::all(128))
                                       : cv::imread(image_path, cv::IMREAD_COLOR);
    if (image.empty()) {
      std::fprintf(stderr, "rcvc_info: cannot read image '%s'\n", image_path.c_str());
      return 1;
    }
    model.infer(image, ColorOrder::kBGR);  // warm-up
    const int runs = 5;
    const auto t0 = std::chrono::steady_clock::now();
    rcvc_depth::core::DepthOutput out;
    for (int i = 0; i < runs; ++i) out = model.infer(image, ColorOrder::kBGR);
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() /
        runs;
    std::printf("  image %dx%d -> depth %ldx%ld: %.1f ms per frame (%d runs), depth %.3g..%.3g\n",
                image.cols, image.rows, static_cast<long>(out.depth.size(3)),
                static_cast<long>(out.depth.size(2)), ms, runs, out.depth.min().item<double>(),
                out.depth.max().item<double>());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_info: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
