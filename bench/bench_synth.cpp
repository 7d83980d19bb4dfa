// Rendering speed of the synthetic driving scenes on one core (issue goal: >= 20
// frames/s at 640x192). Prints frames per second over a drive.
#include <chrono>
#include <cstdio>
#include <cstdlib>

#include "rcvc_depth/core/synth/sequence.h"

int main(int argc, char** argv) {
  namespace synth = rcvc_depth::core::synth;
  synth::SequenceConfig cfg;
  cfg.frames = argc > 1 ? std::atoi(argv[1]) : 100;
  cfg.width = argc > 2 ? std::atoi(argv[2]) : 640;
  cfg.height = argc > 3 ? std::atoi(argv[3]) : 192;
  const synth::Sequence seq(cfg);
  synth::Renderer renderer(seq.camera());
  synth::RenderedFrame frame;
  seq.render(0, &renderer, &frame);  // warm-up
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < seq.size(); ++i) seq.render(i, &renderer, &frame);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("bench_synth: %d frames %dx%d on one thread: %.1f ms/frame, %.1f frames/s\n",
              seq.size(), cfg.width, cfg.height, 1e3 * s / seq.size(), seq.size() / s);
  return 0;
}
