// bench_map: the time to fuse one depth cloud into the OctoMap (ray casting from the
// camera, OccupancyMap::insert) per decimation, on a drive's frames with the shipped metric
// model, beside the depth pipeline's time per frame: whether a mapper keeps up with a 10 Hz
// camera. Prints the CPU it ran on.
//   bench_map --model models/default_metric.rcvc --drive DRIVE [--frames 30] [--threads 2]
// Rays cut at 20 m (rcvc_map's default) and 40 m; decimation 1, 2 (the default) and 4.
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/mapping/drive_map.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;

namespace {

std::string cpu_model() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  }
  return "unknown CPU";
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  std::string model_path, drive_path;
  int frames = 30, threads = 2;
  double resolution = 0.2;
  cli::Parser cli("bench_map", "--model FILE --drive DRIVE [options]",
                  "Milliseconds to fuse a depth cloud into an OctoMap, per decimation.");
  cli.text("model", &model_path, "metric depth model [required]", "FILE")
      .text("drive", &drive_path, "drive folder (rcvc_map's DRIVE) [required]", "DIR")
      .number("frames", &frames, "frames per decimation")
      .number("threads", &threads, "torch threads")
      .number("resolution", &resolution, "voxel edge, metres");
  try {
    if (!cli.parse_or_throw(argc, argv)) return 0;
    if (model_path.empty() || drive_path.empty()) throw std::invalid_argument("need --model and --drive");
  } catch (const std::exception& e) {
    return cli.usage_error(e.what());
  }
  try {
    configure_threads(threads);
    const kitti::DriveFrames drive = kitti::read_drive(drive_path);
    auto model = std::make_shared<DepthModel>(DepthModel::load(model_path));
    std::printf("CPU: %s, %d torch threads; %d frames of %s, %.2f m voxels\n\n",
                cpu_model().c_str(), threads, frames, drive_path.c_str(), resolution);
    std::printf("| rays cut at | decimation | points a cloud | fusion ms a cloud | clouds a second |\n");
    std::printf("|---|---|---|---|---|\n");
    const kitti::DriveFrames no_truth{drive.folder, drive.images, {}, drive.poses, drive.K};
    for (double range : {20.0, 40.0}) {
      for (int d : {1, 2, 4}) {
        DriveMapConfig c;
        c.map.resolution = resolution;
        c.map.max_range = range;
        c.depth.decimation = d;
        c.frames = frames;
        const DriveMaps m = map_drive(no_truth, model, c);
        std::printf("| %.0f m | %d | %.0f | %.1f | %.1f |\n", range, d,
                    double(m.points) / double(std::max<size_t>(1, m.clouds)), m.fuse_ms,
                    1000.0 / m.fuse_ms);
        std::fflush(stdout);
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_map: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
