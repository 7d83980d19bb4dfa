// rcvc_map: a recorded drive fused into an OctoMap from the depth clouds a model gives (the
// depth nodelet's rules), written as a .bt file and a top view; on a drive with true depth
// (the synthetic drives) the same map from the true depth beside it, and the two compared
// voxel by voxel (core/mapping/drive_map.h).
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/core/mapping/drive_map.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;

namespace {

struct Options {
  std::string model, out, json;
  std::vector<std::string> drive;
  DriveMapConfig map;
  double camera_height = 1.65;
  int threads = 0;
};

bool parse(int argc, char** argv, Options& o) {
  o.map.depth.decimation = 2;
  cli::Parser cli("rcvc_map", "--model FILE.rcvc --out PREFIX [options] DRIVE",
                  "A drive's depth clouds fused into an OctoMap (PREFIX.bt, PREFIX.png: a top view\n"
                  "coloured by height, the trajectory in white); with true depth in the drive, the\n"
                  "true map too (PREFIX_truth.bt, _truth.png) and the comparison.");
  cli.text("model", &o.model, "metric depth model to run; 'truth' maps the true depth only", "FILE")
      .text("out", &o.out, "prefix of the files written [required]", "PREFIX")
      .text("json", &o.json, "also write the figures here", "FILE")
      .number("resolution", &o.map.map.resolution, "voxel edge in metres", "M")
      .number("max-range", &o.map.map.max_range,
              "rays are cut here: free up to it, no occupied voxel (<= 0: no limit)", "M")
      .number("decimation", &o.map.depth.decimation, "every n-th pixel of the depth in u and v")
      .number("max-depth", &o.map.depth.max_depth, "cloud points farther are dropped (0: none)", "M")
      .number("edge-threshold", &o.map.depth.edge_threshold,
              "drop cloud points at depth edges: a neighbour's depth differs by more than this "
              "fraction (0: off)")
      .number("min-confidence", &o.map.depth.min_confidence,
              "drop cloud points whose flip confidence (the depth of the mirrored image "
              "agreeing, min/max ratio) is below this; > 0 runs the second inference (0: off)")
      .number("first", &o.map.first, "first frame")
      .number("frames", &o.map.frames, "frames to fuse (0: all)")
      .number("stride", &o.map.stride, "every n-th frame")
      .number("tolerance", &o.map.tolerance,
              "metres: a predicted occupied voxel this near a true one counts in the "
              "'within' precision (and the reverse for recall)", "M")
      .number("camera-height", &o.camera_height, "metres above the road, for the top view's colours")
      .number("threads", &o.threads, "torch threads (0: all cores)")
      .positional("DRIVE", &o.drive)
      .epilog("DRIVE: a KITTI raw drive folder (<date>/<drive>: image_02/data, poses.txt, "
              "../calib_cam_to_cam.txt)\nor an odometry sequence (image_0, calib.txt, poses.txt).");
  if (!cli.parse_or_throw(argc, argv)) return false;
  o.map.depth.flip_confidence = o.map.depth.min_confidence > 0;
  if (o.model.empty() || o.out.empty() || o.drive.size() != 1) {
    throw std::invalid_argument("need --model, --out and one DRIVE folder");
  }
  return true;
}

void write_map(const OccupancyMap& map, const std::string& prefix, double camera_height) {
  map.write_bt(prefix + ".bt");
  kitti::write_png_atomic(prefix + ".png", top_view(map, camera_height));
  std::printf("wrote %s.bt and %s.png (%zu occupied voxels)\n", prefix.c_str(), prefix.c_str(),
              map.occupied_voxels().size());
}

std::string json_of(const DriveMaps& m, const Options& o) {
  char head[512];
  std::snprintf(head, sizeof(head),
                "{\n  \"drive\": \"%s\",\n  \"model\": \"%s\",\n  \"resolution\": %g,\n"
                "  \"max_range\": %g,\n  \"decimation\": %d,\n  \"edge_threshold\": %g,\n"
                "  \"min_confidence\": %g,\n"
                "  \"clouds\": %zu,\n  \"points\": %zu,\n  \"infer_ms\": %.2f,\n  \"fuse_ms\": %.2f",
                o.drive[0].c_str(), o.model.c_str(), o.map.map.resolution, o.map.map.max_range,
                o.map.depth.decimation, o.map.depth.edge_threshold, o.map.depth.min_confidence,
                m.clouds, m.points, m.infer_ms, m.fuse_ms);
  std::string s = head;
  if (m.comparison) {
    char field[128];
    for (const auto& [name, value] : figures(*m.comparison)) {
      std::snprintf(field, sizeof(field), ",\n  \"%s\": %.6g", name.c_str(), value);
      s += field;
    }
  }
  return s + "\n}\n";
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  Options o;
  try {
    if (!parse(argc, argv, o)) return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_map: %s (--help for usage)\n", e.what());
    return 2;
  }
  try {
    configure_threads(o.threads);
    const kitti::DriveFrames drive = kitti::read_drive(o.drive[0]);
    std::shared_ptr<DepthModel> model;
    if (o.model != "truth") model = std::make_shared<DepthModel>(DepthModel::load(o.model));
    const DriveMaps m = map_drive(drive, model, o.map);
    std::printf("%zu clouds, %zu points; depth %.1f ms a frame, fusion %.1f ms a cloud\n", m.clouds,
                m.points, m.infer_ms, m.fuse_ms);
    const std::string parent = std::filesystem::path(o.out).parent_path().string();
    if (!parent.empty()) std::filesystem::create_directories(parent);
    write_map(m.predicted, o.out, o.camera_height);
    if (m.truth) write_map(*m.truth, o.out + "_truth", o.camera_height);
    if (m.comparison) std::printf("%s", describe(*m.comparison).c_str());
    if (!o.json.empty()) kitti::write_text_atomic(o.json, json_of(m, o));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_map: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
