// rcvc_synth: renders synthetic KITTI-like drives with exact depth, poses and
// moving-object masks, in the KITTI raw layout, with split files and optional bags.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "rcvc_depth/tools/cli.h"
#include "rcvc_depth/core/synth/drive_writer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/synth/variation.h"
#include "rcvc_depth/ros/synth_bag_writer.h"

namespace cli = rcvc_depth::cli;
namespace synth = rcvc_depth::core::synth;
namespace kitti = rcvc_depth::core::kitti;
namespace fs = std::filesystem;

namespace {

struct Options {
  std::string out;
  int drives = 4;
  int test_drives = 1;
  int frames = 100;
  int width = 640;
  int height = 192;
  uint64_t seed = 1;
  bool exposure_drift = true;
  std::string style = "day";
  std::string vary = "none";
  bool bags = false;
  std::string split = "synthetic";
  std::string date = "2026_01_01";
};

void add_options(cli::Parser& p, Options* o) {
  p.text("out", &o->out, "dataset root (KITTI raw layout) [required]", "DIR")
      .number("drives", &o->drives, "drives to render")
      .number("test-drives", &o->test_drives, "of which the last M form the test split", "M")
      .number("frames", &o->frames, "frames per drive, 10 Hz", "F")
      .number("width", &o->width, "image width", "W")
      .number("height", &o->height, "image height", "H")
      .number("seed", &o->seed, "scene seed; same seed, same bytes", "S")
      .flag("no-exposure-drift", &o->exposure_drift, "constant exposure", false)
      .choice("style", &o->style, {"day", "dusk"},
              "look of the towns: dusk = low warm sun, other walls")
      .text("vary", &o->vary,
            "what differs per drive: all, none or a list of layout, shadows, texture, camera, "
            "intrinsics, sensor (docs/training.md)",
            "LIST")
      .flag("bag", &o->bags, "also write DIR/bags/<drive>.bag (image, camera_info, tf)")
      .text("split", &o->split, "split folder name under DIR/splits", "NAME")
      .text("date", &o->date, "KITTI date folder", "DATE");
}

// Drive d's date folder when every drive has its own calibration: the year of `date`,
// month 1 + (d - 1) / 28, day 1 + (d - 1) % 28.
std::string drive_date(const std::string& date, int drive) {
  char d[32];
  std::snprintf(d, sizeof(d), "%.4s_%02d_%02d", date.c_str(), 1 + (drive - 1) / 28,
                1 + (drive - 1) % 28);
  return d;
}

}  // namespace

int main(int argc, char** argv) {
  Options opt;
  cli::Parser cli("rcvc_synth", "--out DIR [options]",
                  "Renders synthetic KITTI-like drives with exact depth, poses and moving-object "
                  "masks.");
  add_options(cli, &opt);
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  if (opt.out.empty()) return cli.usage_error("--out is required");
  if (opt.drives < 1 || opt.test_drives < 0 || opt.test_drives > opt.drives || opt.frames < 3 ||
      opt.width < 32 || opt.height < 32) {
    return cli.usage_error(
        "need drives >= 1, 0 <= test-drives <= drives, frames >= 3, size >= 32x32");
  }
  synth::Variation variation;
  try {
    variation = synth::Variation::parse(opt.vary);
  } catch (const std::invalid_argument& e) {
    return cli.usage_error(std::string("--vary: ") + e.what());
  }
  if (variation.intrinsics && opt.drives > 12 * 28)
    return cli.usage_error("--vary intrinsics: at most 336 drives (one date folder each)");
  try {
    if (opt.bags) fs::create_directories(fs::path(opt.out) / "bags");
    std::vector<kitti::DriveRecord> train, test;
    const auto t0 = std::chrono::steady_clock::now();
    const bool tty = ::isatty(::fileno(stdout));
    for (int drive = 1; drive <= opt.drives; ++drive) {
      synth::SequenceConfig cfg;
      cfg.seed = opt.seed * 1000 + drive;
      cfg.frames = opt.frames;
      cfg.width = opt.width;
      cfg.height = opt.height;
      cfg.exposure_drift = opt.exposure_drift;
      cfg.scene.style = opt.style == "dusk" ? synth::SceneStyle::kDusk : synth::SceneStyle::kDay;
      cfg = synth::vary(cfg, variation);
      const synth::Sequence seq(cfg);
      synth::Renderer renderer(seq.camera());
      // KITTI keeps one calibration per date: a drive with its own intrinsics, its own date.
      const std::string date = variation.intrinsics ? drive_date(opt.date, drive) : opt.date;
      synth::KittiDriveWriter writer(opt.out, date, drive, seq.camera());
      if (variation.any()) std::printf("drive %d: %s\n", drive, synth::describe_camera(cfg).c_str());
      std::unique_ptr<rcvc_depth::ros_layer::SynthBagWriter> bag;
      char name[64];
      std::snprintf(name, sizeof(name), "%s_drive_%04d_sync.bag", date.c_str(), drive);
      if (opt.bags) {
        bag = std::make_unique<rcvc_depth::ros_layer::SynthBagWriter>(
            (fs::path(opt.out) / "bags" / name).string(), seq.camera(), seq.base_to_camera());
      }
      synth::RenderedFrame frame;
      for (int i = 0; i < seq.size(); ++i) {
        seq.render(i, &renderer, &frame);
        writer.add(i, seq.time(i), seq.camera_pose(i), frame);
        if (bag) bag->add(seq.time(i), seq.base_pose(i), frame);
        if (tty) {
          std::printf("\rdrive %d/%d frame %d/%d", drive, opt.drives, i + 1, seq.size());
          std::fflush(stdout);
        }
      }
      if (bag) bag->close();
      const kitti::DriveRecord rec = writer.finish();
      if (!tty) std::printf("drive %d/%d: %d frames\n", drive, opt.drives, seq.size());
      (drive > opt.drives - opt.test_drives ? test : train).push_back(rec);
    }
    kitti::write_splits(opt.out, opt.split, train, test);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("\nrcvc_synth: %d drives x %d frames (%dx%d) in %.1f s -> %s\n", opt.drives,
                opt.frames, opt.width, opt.height, s, opt.out.c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nrcvc_synth: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
