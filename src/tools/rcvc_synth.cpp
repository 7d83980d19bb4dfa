// rcvc_synth: renders synthetic KITTI-like drives with exact depth, poses and
// moving-object masks, in the KITTI raw layout, with split files and optional bags.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "rcvc_depth/core/synth/kitti_writer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/ros/synth_bag_writer.h"

namespace synth = rcvc_depth::core::synth;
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
  bool bags = false;
  std::string split = "synthetic";
  std::string date = "2026_01_01";
};

void usage() {
  const Options d;
  std::printf(
      "usage: rcvc_synth --out DIR [options]\n"
      "  --out DIR             dataset root (KITTI raw layout) [required]\n"
      "  --drives N            drives to render (default %d)\n"
      "  --test-drives M       of which the last M form the test split (default %d)\n"
      "  --frames F            frames per drive, 10 Hz (default %d)\n"
      "  --width W --height H  image size (default %dx%d)\n"
      "  --seed S              scene seed; same seed, same bytes (default %llu)\n"
      "  --no-exposure-drift   constant exposure\n"
      "  --style day|dusk      look of the towns: dusk = low warm sun, other walls (default day)\n"
      "  --bag                 also write DIR/bags/<drive>.bag (image, camera_info, tf)\n"
      "  --split NAME          split folder name under DIR/splits (default %s)\n"
      "  --date DATE           KITTI date folder (default %s)\n",
      d.drives, d.test_drives, d.frames, d.width, d.height, static_cast<unsigned long long>(d.seed),
      d.split.c_str(), d.date.c_str());
}

bool parse(int argc, char** argv, Options* o) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](const char* name) -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(std::string(name) + " needs a value");
      return argv[++i];
    };
    if (a == "--help" || a == "-h") {
      usage();
      std::exit(0);
    } else if (a == "--out") {
      o->out = value("--out");
    } else if (a == "--drives") {
      o->drives = std::stoi(value("--drives"));
    } else if (a == "--test-drives") {
      o->test_drives = std::stoi(value("--test-drives"));
    } else if (a == "--frames") {
      o->frames = std::stoi(value("--frames"));
    } else if (a == "--width") {
      o->width = std::stoi(value("--width"));
    } else if (a == "--height") {
      o->height = std::stoi(value("--height"));
    } else if (a == "--seed") {
      o->seed = std::stoull(value("--seed"));
    } else if (a == "--no-exposure-drift") {
      o->exposure_drift = false;
    } else if (a == "--style") {
      o->style = value("--style");
      if (o->style != "day" && o->style != "dusk")
        throw std::invalid_argument("--style must be day or dusk, got '" + o->style + "'");
    } else if (a == "--bag") {
      o->bags = true;
    } else if (a == "--split") {
      o->split = value("--split");
    } else if (a == "--date") {
      o->date = value("--date");
    } else {
      std::fprintf(stderr, "rcvc_synth: unknown argument '%s'\n", a.c_str());
      return false;
    }
  }
  if (o->out.empty()) {
    std::fprintf(stderr, "rcvc_synth: --out is required\n");
    return false;
  }
  if (o->drives < 1 || o->test_drives < 0 || o->test_drives > o->drives || o->frames < 3 ||
      o->width < 32 || o->height < 32) {
    std::fprintf(stderr,
                 "rcvc_synth: need drives >= 1, 0 <= test-drives <= drives, frames >= 3, "
                 "size >= 32x32\n");
    return false;
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  Options opt;
  try {
    if (!parse(argc, argv, &opt)) {
      usage();
      return 2;
    }
    if (opt.bags) fs::create_directories(fs::path(opt.out) / "bags");
    std::vector<synth::DriveRecord> train, test;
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
      const synth::Sequence seq(cfg);
      synth::Renderer renderer(seq.camera());
      synth::KittiDriveWriter writer(opt.out, opt.date, drive, seq.camera());
      std::unique_ptr<rcvc_depth::ros_layer::SynthBagWriter> bag;
      char name[64];
      std::snprintf(name, sizeof(name), "%s_drive_%04d_sync.bag", opt.date.c_str(), drive);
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
      const synth::DriveRecord rec = writer.finish();
      if (!tty) std::printf("drive %d/%d: %d frames\n", drive, opt.drives, seq.size());
      (drive > opt.drives - opt.test_drives ? test : train).push_back(rec);
    }
    synth::write_splits(opt.out, opt.split, train, test);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("\nrcvc_synth: %d drives x %d frames (%dx%d) in %.1f s -> %s\n", opt.drives,
                opt.frames, opt.width, opt.height, s, opt.out.c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nrcvc_synth: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
