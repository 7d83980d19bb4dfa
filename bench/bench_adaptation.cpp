// Time of one online-adaptation window at the model's resolution (config/adaptation.yaml's
// defaults, the shipped model): the consistency alone (fine_tune off) and a fine-tuning
// window (consistency + one optimiser step + the guard's held-out evaluation), medians
// over repeated windows of a synthetic drive after warm-up.
// Each measurement alternates, in this one process, the inference path (oneDNN
// convolutions, folded batch norm: DepthNet, PoseNet and OffsetNet) with the "before"
// (switches().onednn_inference off: LibTorch's own convolution choice, module forwards),
// and so do the parts of the consistency (one DepthNet forward, one PoseNet pair, one
// OffsetNet DFA term); ratios are of medians from the same run.
// The frames of a window share each network's forward (compute_objective); the line
// "one forward per frame -> shared" compares the two, and --own-forwards 1 runs the parts
// and the fine-tuning windows with one forward per frame (before/after in two runs).
// The lines "f_dc: grid_sample -> one-pass columns" compare deform_conv2d's two column
// builders without autograd (switches().direct_deform); "a lone window -> the next of a
// stream" a window computing all its forwards against the next window of a stream, which
// reuses those on the two frames it shares with the last (OnlineAdapter's forward memo).
// The other consistency lines are of lone windows.
//   bench_adaptation [--model FILE] [--threads N] [--repeats R] [--own-forwards 0|1]
#include <algorithm>
#include <cstdio>
#include <functional>
#include <string>

#include "bench_util.h"
#include "rcvc_depth/core/adapt/adaptation.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/nets/deform_conv.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;

namespace {

using rcvc_bench::now_ms;

// Medians of f() with a switch off ("before") and on, alternating; by default the
// inference path's.
struct Paired {
  double before, after;
};
Paired paired(int repeats, const std::function<void()>& f,
              std::atomic<bool>& on_switch = switches().onednn_inference) {
  std::vector<double> t[2];
  for (int i = 0; i < 2 * repeats; ++i) {
    const bool on = i % 2 == 1;
    on_switch = on;
    const double t0 = now_ms();
    f();
    t[on].push_back(now_ms() - t0);
  }
  on_switch = true;
  return {rcvc_bench::median(t[0]), rcvc_bench::median(t[1])};
}

void print_paired(const char* what, const Paired& p) {
  std::printf("  %-44s before %7.1f ms, now %6.1f ms  (%.2fx)\n", what, p.before, p.after,
              p.before / p.after);
}

// The command line's settings (the usage at the top of this file); an unknown option, or
// one without a value, is passed over.
struct Settings {
  std::string model = std::string(RCVC_SOURCE_DIR) + "/models/default.rcvc";
  int threads = 0, repeats = 7;
  bool own_forwards = false;
};

Settings parse_options(int argc, char** argv) {
  Settings s;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--model")
      s.model = argv[i + 1];
    else if (a == "--threads")
      s.threads = std::stoi(argv[i + 1]);
    else if (a == "--repeats")
      s.repeats = std::stoi(argv[i + 1]);
    else if (a == "--own-forwards")
      s.own_forwards = std::string(argv[i + 1]) == "1";
  }
  return s;
}

// config/adaptation.yaml's defaults with fine-tuning on, every window after the first
// training and the guard never rolling back.
AdaptationConfig adaptation_config(const std::string& model) {
  AdaptationConfig cfg;
  cfg.model_path = model;
  cfg.fine_tune = true;
  cfg.holdout_every = 1000000;  // window 0 held out, all later ones train
  cfg.guard_threshold = 1e9;    // time every step, never roll back
  cfg.snapshot_every = 0;
  return cfg;
}

// The frames of a synthetic drive at the model's size, 2 * repeats + 4 of them, prepared.
std::vector<AdaptFrame> render_drive(OnlineAdapter& a, int repeats) {
  synth::SequenceConfig sc;
  sc.width = a.card().width;
  sc.height = a.card().height;
  sc.frames = 2 * repeats + 4;
  const synth::Sequence seq(sc);
  synth::Renderer r(seq.camera());
  synth::RenderedFrame f;
  std::vector<AdaptFrame> frames;
  const auto& c = seq.camera();
  for (int i = 0; i < seq.size(); ++i) {
    seq.render(i, &r, &f);
    frames.push_back(a.prepare(f.rgb, ColorOrder::kRGB, c.fx, c.fy, c.cx, c.cy));
  }
  return frames;
}

// The consistency's measurements of lone windows, before/after.
struct Consistency {
  Paired eval, shared, direct;
};

// The consistency alone (fine_tune off: the weights never change) and its parts.
// --own-forwards 1: everything but the line comparing the two (the consistency, the
// parts, the fine-tuning windows) one forward per frame, as before they were shared.
// A lone window: nothing kept from an earlier one (the memo cleared before each).
Consistency measure_consistency(OnlineAdapter& a, const std::vector<AdaptFrame>& frames,
                                const Settings& s) {
  switches().shared_forwards = !s.own_forwards;
  auto lone = [&] {
    a.forward_memo().clear();
    a.evaluate(frames[1], frames[2], frames[3]);
  };
  Consistency c;
  c.eval = paired(s.repeats, lone);
  // Both on the inference path: one forward per frame ("before") against the window's
  // frames sharing each network's forward.
  c.shared = paired(s.repeats, lone, switches().shared_forwards);
  switches().shared_forwards = !s.own_forwards;  // (paired() left it on)
  // f_dc without autograd: grid_sample's columns ("before") against the one-pass columns.
  c.direct = paired(s.repeats, lone, switches().direct_deform);
  return c;
}

// Successive windows of a stream, (k, k+1, k+2) then (k+1, k+2, k+3): a lone window
// ("before": the memo cleared) against the next window, which finds the outputs on the
// two frames it shares with the last one in the memo (AdaptationConfig::reuse_forwards).
// *hits: the DepthNet outputs taken from the memo; the memo is left cleared.
Paired measure_stream(OnlineAdapter& a, const std::vector<AdaptFrame>& frames, int repeats,
                      long* hits) {
  std::atomic<bool> in_stream{false};
  int next_window = 0;
  const long depth_hits = a.forward_memo().depth.hits();
  const Paired stream = paired(
      repeats,
      [&] {
        if (!in_stream) a.forward_memo().clear();
        const int k = next_window++;
        a.evaluate(frames[k], frames[k + 1], frames[k + 2]);
      },
      in_stream);
  *hits = a.forward_memo().depth.hits() - depth_hits;
  a.forward_memo().clear();
  return stream;
}

// The parts of the consistency, before/after: one DepthNet forward, one PoseNet pair, one
// OffsetNet DFA term (and that term with either column builder).
struct Parts {
  Paired depth, pose, dfa, dfa_direct;
};

Parts measure_parts(OnlineAdapter& a, const std::vector<AdaptFrame>& frames, int repeats) {
  Trainer& t = a.trainer();
  const torch::Tensor x0 = frames[1].image, x1 = frames[2].image;
  Parts p;
  torch::NoGradGuard no_grad;  // as Trainer::evaluate
  t.depth().eval();
  t.pose()->eval();
  t.offset()->eval();
  p.depth = paired(repeats, [&] { t.depth().forward(x0); });
  p.pose = paired(repeats, [&] { t.pose()->transform(x0, x1, 1); });
  const int level = int(t.offset()->options().depth_feature_level);
  const torch::Tensor f0 = t.depth().forward(x0).features.at(level);
  const torch::Tensor f1 = t.depth().forward(x1).features.at(level);
  p.dfa = paired(repeats, [&] { t.offset()->dfa_loss(x0, x1, f0, f1); });
  p.dfa_direct = paired(
      repeats, [&] { t.offset()->dfa_loss(x0, x1, f0, f1); }, switches().direct_deform);
  return p;
}

// Per fine-tuning window, [0] before and [1] on the inference path: the consistency, the
// update (step + guard) and the optimiser step, ms.
struct FineTuning {
  std::vector<double> consistency[2], update[2], step_ms[2];
};

// Fine-tuning windows, alternating too: each window's consistency follows the previous
// window's optimiser step, so the inference path refolds its weights in it.
FineTuning measure_fine_tuning(OnlineAdapter& a, const std::vector<AdaptFrame>& frames,
                               int repeats) {
  FineTuning ft;
  a.process(frames[0], frames[1], frames[2]);  // held out (and warm-up)
  a.process(frames[1], frames[2], frames[3]);  // warm-up step
  for (int i = 2; i + 2 < repeats + 4; ++i) {
    for (bool on : {false, true}) {
      switches().onednn_inference = on;
      const WindowResult w = a.process(frames[i], frames[i + 1], frames[i + 2]);
      ft.consistency[on].push_back(w.eval_ms);
      ft.update[on].push_back(w.update_ms);
      ft.step_ms[on].push_back(w.step_ms);
    }
  }
  switches().onednn_inference = true;
  return ft;
}

// The summary at the inference path, then every before/after line.
void print_report(const Settings& s, const OnlineAdapter& a, int threads, const Consistency& c,
                  const Paired& stream, long stream_hits, const Parts& p, const FineTuning& ft) {
  using rcvc_bench::median;
  std::printf(
      "bench_adaptation: %s at %dx%d, %d threads, %zu windows (PoseNet, DFA + VDA)%s\n"
      "  consistency (objective, no grad):          median %.0f ms\n"
      "  fine-tuning (1 step + guard evaluation):   median %.0f ms\n"
      "    of which the optimiser step:             median %.0f ms\n"
      "  one adaptation window (sum):               median %.0f ms\n",
      s.model.c_str(), a.card().width, a.card().height, threads, ft.consistency[1].size(),
      s.own_forwards ? ", one forward per frame" : "", c.eval.after, median(ft.update[1]),
      median(ft.step_ms[1]), median(ft.consistency[1]) + median(ft.update[1]));
  std::printf("before (switches().onednn_inference off), alternating in this process, %d each:\n",
              s.repeats);
  print_paired("consistency (fine_tune off)", c.eval);
  print_paired("  one forward per frame -> shared", c.shared);
  print_paired("  f_dc: grid_sample -> one-pass columns", c.direct);
  print_paired("  a lone window -> the next of a stream", stream);
  print_paired("  DepthNet forward (of 3)", p.depth);
  print_paired("  PoseNet pair (of 2)", p.pose);
  print_paired("  OffsetNet DFA term (of 2)", p.dfa);
  print_paired("    f_dc: grid_sample -> one-pass columns", p.dfa_direct);
  print_paired("fine-tuning window: consistency (refolds)",
               {median(ft.consistency[0]), median(ft.consistency[1])});
  print_paired("fine-tuning window: step + guard", {median(ft.update[0]), median(ft.update[1])});
  std::printf("stream windows: %ld DepthNet outputs of %d frames taken from the memo\n",
              stream_hits, 3 * s.repeats);
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  const Settings s = parse_options(argc, argv);
  const int threads = configure_threads(s.threads);
  OnlineAdapter a(adaptation_config(s.model));
  const std::vector<AdaptFrame> frames = render_drive(a, s.repeats);
  // Warm-up of both paths (first-call allocations, the first fold).
  for (bool on : {false, true}) {
    switches().onednn_inference = on;
    a.evaluate(frames[0], frames[1], frames[2]);
  }
  const Consistency c = measure_consistency(a, frames, s);
  long stream_hits = 0;
  const Paired stream = measure_stream(a, frames, s.repeats, &stream_hits);
  const Parts p = measure_parts(a, frames, s.repeats);
  const FineTuning ft = measure_fine_tuning(a, frames, s.repeats);
  print_report(s, a, threads, c, stream, stream_hits, p, ft);
  return 0;
}
