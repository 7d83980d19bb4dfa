// Time of one online-adaptation window at the model's resolution (config/adaptation.yaml's
// defaults, the shipped model): the consistency alone (fine_tune off) and a fine-tuning
// window (consistency + one optimiser step + the guard's held-out evaluation), medians
// over repeated windows of a synthetic drive after warm-up.
//   bench_adaptation [--model FILE] [--threads N] [--repeats R]
#include <algorithm>
#include <cstdio>
#include <string>

#include "bench_util.h"
#include "rcvc_depth/core/adaptation.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;

int main(int argc, char** argv) {
  prepare_process(argv);
  std::string model = std::string(RCVC_SOURCE_DIR) + "/models/default.rcvc";
  int threads = 0, repeats = 7;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--model")
      model = argv[i + 1];
    else if (a == "--threads")
      threads = std::stoi(argv[i + 1]);
    else if (a == "--repeats")
      repeats = std::stoi(argv[i + 1]);
  }
  threads = configure_threads(threads);
  AdaptationConfig cfg;
  cfg.model_path = model;
  cfg.fine_tune = true;
  cfg.holdout_every = 1000000;  // window 0 held out, all later ones train
  cfg.guard_threshold = 1e9;    // time every step, never roll back
  cfg.snapshot_every = 0;
  OnlineAdapter a(cfg);
  synth::SequenceConfig sc;
  sc.width = a.card().width;
  sc.height = a.card().height;
  sc.frames = repeats + 4;
  const synth::Sequence seq(sc);
  synth::Renderer r(seq.camera());
  synth::RenderedFrame f;
  std::vector<AdaptFrame> frames;
  const auto& c = seq.camera();
  for (int i = 0; i < seq.size(); ++i) {
    seq.render(i, &r, &f);
    frames.push_back(a.prepare(f.rgb, ColorOrder::kRGB, c.fx, c.fy, c.cx, c.cy));
  }
  std::vector<double> consistency, update;
  a.process(frames[0], frames[1], frames[2]);  // held out (and warm-up)
  a.process(frames[1], frames[2], frames[3]);  // warm-up step
  for (int i = 2; i + 2 < int(frames.size()); ++i) {
    const WindowResult w = a.process(frames[i], frames[i + 1], frames[i + 2]);
    consistency.push_back(w.eval_ms);
    update.push_back(w.update_ms);
  }
  std::printf(
      "bench_adaptation: %s at %dx%d, %d threads, %zu windows (PoseNet, DFA + VDA)\n"
      "  consistency (objective, no grad):          median %.0f ms\n"
      "  fine-tuning (1 step + guard evaluation):   median %.0f ms\n"
      "  one adaptation window (sum):               median %.0f ms\n",
      model.c_str(), a.card().width, a.card().height, threads, consistency.size(),
      rcvc_bench::median(consistency), rcvc_bench::median(update),
      rcvc_bench::median(consistency) + rcvc_bench::median(update));
  return 0;
}
