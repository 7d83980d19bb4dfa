// rcvc_average: the weight average of checkpoints of one model (core::average_checkpoints),
// for example the kept checkpoints of the second half of a training run: written
// atomically, fp32 or fp16, with the last input's card and "averaged_from" naming the inputs.
#include <cstdio>
#include <string>
#include <vector>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/tools/cli.h"

namespace core = rcvc_depth::core;

int main(int argc, char** argv) {
  std::string out, trained_on;
  bool fp16 = false;
  std::vector<std::string> inputs;
  rcvc_depth::cli::Parser p("rcvc_average", "--out FILE.rcvc [--fp16] IN.rcvc IN.rcvc ...",
                            "The weight average of checkpoints of one model.");
  p.text("out", &out, "the averaged checkpoint to write (atomically) [required]", "FILE")
      .flag("fp16", &fp16, "store floating tensors as float16 (a shipped model)")
      .text("trained-on", &trained_on, "the card's trained_on (default: the last input's)", "TEXT")
      .positional("IN.rcvc", &inputs);
  try {
    if (!p.parse_or_throw(argc, argv)) return 0;
    if (out.empty() || inputs.empty()) throw std::invalid_argument("need --out and checkpoints");
  } catch (const std::exception& e) {
    return p.usage_error(e.what());
  }
  try {
    std::vector<core::Checkpoint> ckpts;
    for (const std::string& in : inputs) ckpts.push_back(core::Checkpoint::load(in));
    core::Checkpoint avg = core::average_checkpoints(ckpts);
    if (!trained_on.empty()) avg.card.trained_on = trained_on;
    avg.save(out, fp16);
    std::printf("rcvc_average: %zu checkpoints (%zu tensors) -> %s%s\n", ckpts.size(),
                avg.tensors.size(), out.c_str(), fp16 ? " (fp16)" : "");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rcvc_average: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
