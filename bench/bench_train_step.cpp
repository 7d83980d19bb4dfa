// bench_train_step: where the time of one training step goes. Times Trainer::step
// (ResNet-18 DepthNet + PoseNet + OffsetNet, DFA + VDA, batch 4 at 320x96 by default),
// then runs a few steps under LibTorch's profiler and prints the step's parts
// (the rcvc:: scopes of compute_objective and Trainer::step: DepthNet, PoseNet, the
// photometric loss over the scales, DFA, VDA, backward, Adam) and the operators with the
// most self time, forward and backward. With --data, batches come from a KITTI-layout
// folder and the loader's time per batch is measured too.
//   bench_train_step [--data ROOT] [--width 320 --height 96 --batch 4] [--reps 5]
//                    [--threads 2] [--profile-steps 3] [--known-poses] [--nchw]
//                    [--freeze-bn [--own-forwards]]
// --nchw: every training convolution input NCHW (core/nets/conv_kernels.h off), for before/after.
// --freeze-bn: batch norm on its running statistics (the online fine-tuning's step: compare
// bench_adaptation's optimiser step with --batch 1); the frames then share each network's
// forward, which --own-forwards turns off (before/after).
#include <ATen/record_function.h>
#include <torch/csrc/autograd/profiler_legacy.h>

#include <algorithm>
#include <cstdio>
#include <ctime>
#include <map>
#include <string>
#include <vector>

#include "bench_batch.h"
#include "bench_util.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"

using namespace rcvc_depth::core;
namespace prof = torch::autograd::profiler;

namespace {

using rcvc_bench::now_ms;

// The process's CPU time (all threads, user + system): a step's work, less disturbed than the
// wall clock when other jobs share the cores.
double cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// The command line's settings (the usage at the top of this file).
struct Settings {
  std::string data;
  int width = 320, height = 96, batch_size = 4, reps = 5, threads = 2, profile_steps = 3;
  bool known_poses = false, freeze_bn = false;
};

// Reads the options into *s (--own-forwards and --nchw set their switches() here); false
// after an unknown option, which it names on stderr.
bool parse_options(int argc, char** argv, Settings* s) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&] { return rcvc_bench::option_value(argc, argv, &i, "bench_train_step"); };
    if (a == "--data")
      s->data = next();
    else if (a == "--width")
      s->width = std::stoi(next());
    else if (a == "--height")
      s->height = std::stoi(next());
    else if (a == "--batch")
      s->batch_size = std::stoi(next());
    else if (a == "--reps")
      s->reps = std::stoi(next());
    else if (a == "--threads")
      s->threads = std::stoi(next());
    else if (a == "--profile-steps")
      s->profile_steps = std::stoi(next());
    else if (a == "--known-poses")
      s->known_poses = true;
    else if (a == "--freeze-bn")
      s->freeze_bn = true;  // batch norm on its running statistics, as online fine-tuning
    else if (a == "--own-forwards")
      switches().shared_forwards = false;  // one forward per frame (OffsetNet's too)
    else if (a == "--nchw")
      switches().training_layouts = false;  // before/after of the layouts
    else {
      std::fprintf(stderr, "bench_train_step: unknown option '%s'\n", a.c_str());
      return false;
    }
  }
  return true;
}

// The trainer's configuration: the card's size, no cross-view warm-up, batch norm frozen or
// not, and pose supervision with --known-poses.
TrainerConfig trainer_config(const Settings& s) {
  TrainerConfig cfg;
  cfg.card.width = s.width;
  cfg.card.height = s.height;
  cfg.cross_view_warmup = 0;
  cfg.freeze_batch_norm = s.freeze_bn;
  if (s.known_poses) cfg.objective.pose_supervision = 1;
  return cfg;
}

// The batches the steps cycle through: reps + 2 from the --data folder, returning the
// loader's median ms per batch, or one synthetic batch, returning -1.
double load_batches(const Settings& s, std::vector<TrainBatch>* batches) {
  if (s.data.empty()) {
    batches->push_back(rcvc_bench::synthetic_batch(s.batch_size, s.height, s.width));
    return -1;
  }
  DatasetConfig dc;
  dc.root = s.data;
  dc.split_file = s.data + "/splits/synthetic/train_files.txt";
  dc.width = s.width;
  dc.height = s.height;
  dc.load_poses = s.known_poses;
  const KittiDataset ds(dc);
  DataLoader loader(ds, s.batch_size, 1, 0, false);
  std::vector<double> t;
  for (int b = 0; b < s.reps + 2; ++b) {
    const double t0 = now_ms();
    batches->push_back(loader.get(0, size_t(b)));
    t.push_back(now_ms() - t0);
  }
  return rcvc_bench::median(t);
}

// Training step i: Trainer::step on batch i (cycling), with the known poses if asked.
struct Steps {
  Trainer& trainer;
  const std::vector<TrainBatch>& batches;
  bool known_poses;
  void operator()(int i) const {
    const TrainBatch& b = batches[size_t(i) % batches.size()];
    trainer.step(b, 0, {}, known_poses ? &b.poses : nullptr);
  }
};

// Two warm-up steps, then s.reps timed ones: prints their wall-clock median, min and max and
// their CPU time, and the data loading's time when batches came from a folder (load_ms >= 0).
void time_steps(const Settings& s, const Steps& step, double load_ms) {
  for (int i = 0; i < 2; ++i) step(i);  // warm-up
  std::vector<double> ms, cpu;
  for (int i = 0; i < s.reps; ++i) {
    const double t0 = now_ms(), c0 = cpu_ms();
    step(i);
    ms.push_back(now_ms() - t0);
    cpu.push_back(cpu_ms() - c0);
  }
  std::printf(
      "bench_train_step: Trainer::step, DFA + VDA, %s poses%s%s, batch %d at %dx%d, %d threads: "
      "median %.1f ms (%d steps; min %.1f, max %.1f); CPU time %.1f ms per step\n",
      s.known_poses ? "known" : "PoseNet", s.freeze_bn ? ", frozen batch norm" : "",
      switches().shared_forwards ? "" : ", own forwards", s.batch_size, s.width, s.height,
      s.threads, rcvc_bench::median(ms), s.reps, *std::min_element(ms.begin(), ms.end()),
      *std::max_element(ms.begin(), ms.end()), rcvc_bench::median(cpu));
  if (load_ms >= 0)
    std::printf("data loading (one loader thread, %s): %.1f ms per batch\n", s.data.c_str(),
                load_ms);
}

// What the profiler's events add up to, microseconds over the profiled steps.
struct Profile {
  // Inclusive time of every push/pop range, and self time (minus its children).
  std::map<std::string, double> inclusive, self;
  std::map<std::string, long> calls;
  std::map<std::string, double> conv_by_shape;  // convolution forward/backward by shapes
  std::map<std::string, long> conv_calls;
  double conv_gflop = 0;  // forward work of every convolution that had a backward, per step
  std::map<std::string, double> copy_by_caller;  // aten::copy_ by enclosing operator and shapes
  std::map<std::string, long> copy_calls;
};

// A range the walk over one thread's events has pushed and not yet popped.
struct Open {
  const prof::LegacyEvent* e;
  double children;
};

// The input shapes of an event, "[a,b,...][...]" (cut after 60 characters).
std::string shape_text(const prof::LegacyEvent& e) {
  std::string t;
  for (const auto& s : e.shapes()) {
    if (s.empty()) continue;
    t += "[";
    for (size_t i = 0; i < s.size(); ++i) t += (i ? "," : "") + std::to_string(s[i]);
    t += "]";
    if (t.size() > 60) break;
  }
  return t;
}

// Adds the range o, closed by the pop event e after `us` microseconds, to *p; `stack` holds
// the ranges still open around it.
void add_range(const Open& o, double us, const std::vector<Open>& stack, Profile* p) {
  const std::string name = o.e->name();
  p->inclusive[name] += us;
  p->self[name] += us - o.children;
  p->calls[name] += 1;
  if (name == "aten::mkldnn_convolution" || name == "aten::convolution_backward" ||
      name == "aten::thnn_conv2d" || name == "aten::_slow_conv2d_forward") {
    const std::string key = name + " " + shape_text(*o.e);
    p->conv_by_shape[key] += us - o.children;
    p->conv_calls[key] += 1;
  }
  const auto shapes = o.e->shapes();  // (a copy)
  if (name == "aten::convolution_backward" && shapes.size() >= 3) {
    // [grad_output][input][weight]: 2 * outputs * in-channels * kh * kw flops forward.
    const auto& go = shapes[0];
    const auto& wt = shapes[2];
    if (go.size() == 4 && wt.size() == 4) {
      double outputs = 1;
      for (auto d : go) outputs *= double(d);
      p->conv_gflop += 2.0 * outputs * double(wt[1] * wt[2] * wt[3]) / 1e9;
    }
  }
  if (name == "aten::copy_") {
    const std::string caller = stack.empty() ? "(top)" : stack.back().e->name();
    const std::string key = caller + " " + shape_text(*o.e);
    p->copy_by_caller[key] += us - o.children;
    p->copy_calls[key] += 1;
  }
}

// Walks every thread's push/pop events, pairing them into ranges.
Profile tally(const prof::thread_event_lists& lists) {
  Profile p;
  for (const auto& list : lists) {
    std::vector<Open> stack;
    for (const auto& e : list) {
      const std::string kind = e.kindStr();
      if (kind == "push") {
        stack.push_back({&e, 0.0});
      } else if (kind == "pop" && !stack.empty()) {
        const Open o = stack.back();
        stack.pop_back();
        const double us = o.e->cpuElapsedUs(e);
        add_range(o, us, stack, &p);
        if (!stack.empty()) stack.back().children += us;
      }
    }
  }
  return p;
}

// s.profile_steps steps under LibTorch's profiler: their events, and *profiled_ms the wall
// clock per step under it.
prof::thread_event_lists run_profiled(const Settings& s, const Steps& step, double* profiled_ms) {
  prof::enableProfilerLegacy(torch::profiler::impl::ProfilerConfig(
      torch::profiler::impl::ProfilerState::CPU, /*report_input_shapes=*/true));
  const double p0 = now_ms();
  for (int i = 0; i < s.profile_steps; ++i) step(i);
  *profiled_ms = (now_ms() - p0) / s.profile_steps;
  return prof::disableProfilerLegacy();
}

// The step's parts: the rcvc:: scopes' inclusive time per step and share of the step.
void print_parts(const Profile& p, int profile_steps, double profiled_ms) {
  const double n = profile_steps;
  std::printf("\nprofiled: %d steps, %.1f ms per step under the profiler\n\n", profile_steps,
              profiled_ms);
  std::printf("| part (rcvc:: scope, inclusive) | ms per step | share |\n|---|---|---|\n");
  for (const char* part : {"rcvc::depthnet", "rcvc::posenet", "rcvc::photometric", "rcvc::dfa",
                           "rcvc::vda", "rcvc::backward", "rcvc::adam"}) {
    const double v = p.inclusive.count(part) ? p.inclusive.at(part) / 1000.0 / n : 0.0;
    std::printf("| %s | %.1f | %.1f %% |\n", part, v, 100.0 * v / profiled_ms);
  }
}

// The convolutions' floor: their work at the rate one mid-size convolution reaches alone
// (forward + backward, batch 4, 64 -> 64 3x3 at 80x24, channels-last), timed here.
// (Reading p->self with [] adds the two operators at 0 where they were absent, and so to the
// operator table after this.)
void print_convolution_floor(Profile* p, int profile_steps) {
  auto x = torch::randn({4, 64, 24, 80}).contiguous(torch::MemoryFormat::ChannelsLast);
  x.requires_grad_(true);
  auto w = (torch::randn({64, 64, 3, 3}) * 0.05).requires_grad_(true);
  auto g = torch::randn({4, 64, 24, 80}).contiguous(torch::MemoryFormat::ChannelsLast);
  std::vector<double> t;
  for (int i = 0; i < 12; ++i) {
    const double t0 = now_ms();
    torch::autograd::grad({torch::conv2d(x, w, {}, 1, 1)}, {x, w}, {g});
    t.push_back(now_ms() - t0);
  }
  const double rate = 3 * 2.0 * 4 * 64 * 24 * 80 * 64 * 9 / 1e9 / (rcvc_bench::median(t) / 1e3);
  const double conv_self =
      (p->self["aten::convolution_backward"] + p->self["aten::mkldnn_convolution"]) / 1000.0 /
      profile_steps;
  const double conv_gflop = p->conv_gflop;
  std::printf(
      "\nconvolution work per step: %.1f GFLOP forward + ~%.1f backward = %.1f GFLOP; "
      "one 64 -> 64 3x3 convolution alone runs at %.0f GFLOP/s (forward + backward), so the "
      "convolutions alone need >= %.0f ms per step at that rate; profiled they took %.0f ms "
      "(%.0f GFLOP/s)\n",
      conv_gflop / profile_steps, 2 * conv_gflop / profile_steps, 3 * conv_gflop / profile_steps,
      rate, 3 * conv_gflop / profile_steps / rate * 1e3, conv_self,
      3 * conv_gflop / profile_steps / (conv_self / 1e3));
}

// A markdown table of the `rows` largest entries of `us` (microseconds over the profiled
// steps) with their call counts, per step. (n: the profiled steps.)
void print_table(double n, const char* title, const std::map<std::string, double>& us,
                 const std::map<std::string, long>& count, size_t rows) {
  std::vector<std::pair<double, std::string>> v;
  for (const auto& kv : us) v.push_back({kv.second, kv.first});
  std::sort(v.rbegin(), v.rend());
  std::printf("\n| %s | ms per step | calls per step |\n|---|---|---|\n", title);
  for (size_t i = 0; i < v.size() && i < rows; ++i)
    std::printf("| %s | %.1f | %.0f |\n", v[i].second.c_str(), v[i].first / 1000.0 / n,
                double(count.at(v[i].second)) / n);
}

// The operators with the most self time (the rcvc:: scopes left out), the convolutions by
// shapes and aten::copy_ by caller.
void print_tables(const Profile& p, int profile_steps) {
  const double n = profile_steps;
  std::map<std::string, double> ops;
  for (const auto& kv : p.self)
    if (kv.first.rfind("rcvc::", 0) != 0) ops.insert(kv);
  print_table(n, "operator (self time)", ops, p.calls, 25);
  print_table(n, "convolution (input, weight shapes)", p.conv_by_shape, p.conv_calls, 25);
  print_table(n, "aten::copy_ (caller, shapes)", p.copy_by_caller, p.copy_calls, 20);
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  Settings s;
  if (!parse_options(argc, argv, &s)) return 2;
  configure_threads(s.threads);
  const TrainerConfig cfg = trainer_config(s);
  torch::manual_seed(0);
  Trainer trainer(cfg);

  std::vector<TrainBatch> batches;
  const double load_ms = load_batches(s, &batches);
  const Steps step{trainer, batches, s.known_poses};
  time_steps(s, step, load_ms);
  if (s.profile_steps <= 0) return 0;

  double profiled_ms = 0;
  const prof::thread_event_lists lists = run_profiled(s, step, &profiled_ms);
  Profile p = tally(lists);
  print_parts(p, s.profile_steps, profiled_ms);
  print_convolution_floor(&p, s.profile_steps);
  print_tables(p, s.profile_steps);
  return 0;
}
