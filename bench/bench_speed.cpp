// The C++ side of the speed table (issue 8, docs/speed.md). bench/speed_table.py drives it.
//
//   bench_speed serve [--threads N]
//       Reads one command a line on stdin, answers each with one JSON line on stdout:
//         load MODEL                  DepthModel::load (batch norm folded)
//         frames FILE                 tensors "frames_<W>x<H>" [N, 3, H, W] (an .rcvc file)
//         path fast|reference         DepthModel's inference path (set_fast_inference)
//         kernels prepacked|onednn|libtorch   inference convolutions on oneDNN with
//                                     weights packed once per input size (the default), one
//                                     oneDNN call each (packing every call), or as LibTorch
//                                     1.13 chooses (before issue 15)
//         parity W H OUT              disp_0..3 of every frame at W x H, saved to OUT
//         forward W H REPS            REPS forwards (one frame each, cycling), ms each; page
//                                     faults and CPU time (all threads) per forward
//         infer W H REPS              REPS DepthModel::infer calls on the rgb8 camera frames
//                                     "camera_<W>x<H>" (preprocessing included), ms each
//         infer_parity W H OUT        their disparities (disp_0, model size) saved to OUT
//         profile W H REPS OUT        the same under LibTorch's profiler: a trace in OUT
//         conv CIN COUT H W K REPS nchw|cl   one K x K convolution, batch 1, ms each
//         deform B C H W G REPS fwd|fwdbwd   deform_conv2d, ms each
//         train REPS                  Trainer::step, DFA + VDA, batch 4 at 320 x 96, ms each
//         quit
//       Every timed command runs two untimed repetitions first.
//   bench_speed vda fast|reference N REPS [--threads N]
//       One VDA forward + backward measurement in a fresh process, so that VmHWM (peak
//       resident set) is this variant's alone: {"ms": [...], "hwm_before_kb", "hwm_kb"}.
#include <sys/resource.h>
#include <torch/csrc/autograd/profiler_legacy.h>
#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <opencv2/core.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "bench_batch.h"
#include "bench_util.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/losses/vda_loss.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/nets/deform_conv.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"

using namespace rcvc_depth::core;

namespace {

using Clock = std::chrono::steady_clock;

long minor_faults() {
  rusage r{};
  getrusage(RUSAGE_SELF, &r);
  return r.ru_minflt;
}

double cpu_ms() {  // user + system time of every thread of this process
  rusage r{};
  getrusage(RUSAGE_SELF, &r);
  return (r.ru_utime.tv_sec + r.ru_stime.tv_sec) * 1e3 +
         (r.ru_utime.tv_usec + r.ru_stime.tv_usec) / 1e3;
}

template <class F>
std::vector<double> time_ms(int reps, F&& f, int warmup = 2) {
  for (int i = 0; i < warmup; ++i) f(i);
  std::vector<double> ms;
  for (int i = 0; i < reps; ++i) {
    const auto t0 = Clock::now();
    f(i);
    ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }
  return ms;
}

std::string json_list(const std::vector<double>& v) {
  std::ostringstream os;
  os.precision(6);
  os << "[";
  for (size_t i = 0; i < v.size(); ++i) os << (i ? ", " : "") << v[i];
  os << "]";
  return os.str();
}

void reply(const std::string& body) {
  std::cout << "{" << body << "}" << std::endl;  // endl flushes: the driver waits on it
}

std::string json_str(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += (c == '\n' ? ' ' : c);
  }
  return out + "\"";
}

struct Server {
  std::unique_ptr<DepthModel> model;
  Checkpoint frames;
  std::unique_ptr<Trainer> trainer;
  TrainBatch train_batch;

  torch::Tensor frames_at(int64_t w, int64_t h) const {
    const std::string name = "frames_" + std::to_string(w) + "x" + std::to_string(h);
    const torch::Tensor* t = frames.find(name);
    if (!t) throw std::runtime_error("no tensor " + name + " in the frames file");
    return *t;
  }

  void handle(const std::string& line) {
    std::istringstream in(line);
    std::string cmd;
    in >> cmd;
    if (cmd == "load") {
      std::string path;
      in >> path;
      model = std::make_unique<DepthModel>(DepthModel::load(path));
      reply("\"ok\": true, \"parameters\": " + std::to_string(model->num_parameters()));
    } else if (cmd == "frames") {
      std::string path;
      in >> path;
      frames = Checkpoint::load_tensors(path);
      reply("\"ok\": true, \"tensors\": " + std::to_string(frames.tensors.size()));
    } else if (cmd == "path") {
      std::string which;
      in >> which;
      if (which != "fast" && which != "reference") throw std::runtime_error("path fast|reference");
      model->set_fast_inference(which == "fast");
      reply("\"ok\": true, \"path\": " + json_str(which));
    } else if (cmd == "kernels") {
      std::string which;
      in >> which;
      if (which != "prepacked" && which != "heads_packed" && which != "onednn" &&
          which != "libtorch")
        throw std::runtime_error("kernels prepacked|heads_packed|onednn|libtorch");
      // prepacked: the default (oneDNN with weights packed once per input size, the disparity
      // heads by the one-channel kernel); heads_packed: the heads prepacked too (before the
      // one-channel kernel); onednn: one at::mkldnn_convolution call per convolution (before
      // the prepacking); libtorch: conv2d.
      switches().onednn_inference = which != "libtorch";
      switches().prepacked_inference = which == "prepacked" || which == "heads_packed";
      switches().one_channel_kernel = which == "prepacked";
      reply("\"ok\": true, \"kernels\": " + json_str(which));
    } else if (cmd == "parity") {
      int64_t w = 0, h = 0;
      std::string out;
      in >> w >> h >> out;
      const torch::Tensor x = frames_at(w, h);
      c10::InferenceMode guard;
      std::vector<std::vector<torch::Tensor>> disp(4);
      for (int64_t i = 0; i < x.size(0); ++i) {
        const DepthDecoderOutput o = model->forward(x.narrow(0, i, 1));
        for (int s = 0; s < 4; ++s) disp[s].push_back(o.disp[s]);
      }
      Checkpoint ckpt;
      for (int s = 0; s < 4; ++s) {
        ckpt.tensors.emplace_back("disp_" + std::to_string(s), torch::cat(disp[s], 0).contiguous());
      }
      ckpt.save(out);
      reply("\"ok\": true");
    } else if (cmd == "forward") {
      int64_t w = 0, h = 0;
      int reps = 0;
      in >> w >> h >> reps;
      const torch::Tensor x = frames_at(w, h);
      const int64_t n = x.size(0);
      c10::InferenceMode guard;
      const long f0 = minor_faults();
      const double cpu0 = cpu_ms();
      const auto ms = time_ms(reps, [&](int i) { model->forward(x.narrow(0, i % n, 1)); });
      // Page faults per forward (fresh pages cost ~10 us each on this VM); CPU time of all
      // threads per forward (the 2 untimed ones included, as for the faults).
      const double faults = double(minor_faults() - f0) / (reps + 2);
      const double cpu = (cpu_ms() - cpu0) / (reps + 2);
      reply("\"ms\": " + json_list(ms) + ", \"faults\": " + std::to_string(faults) +
            ", \"cpu_ms\": " + std::to_string(cpu));
    } else if (cmd == "infer" || cmd == "infer_parity") {
      // A camera frame through DepthModel::infer (preprocessing included): the frames file's
      // "camera_<W>x<H>" [N, H, W, 3] holds 8-bit values as floats, used as rgb8 frames.
      int64_t w = 0, h = 0;
      in >> w >> h;
      const std::string name = "camera_" + std::to_string(w) + "x" + std::to_string(h);
      const torch::Tensor* t = frames.find(name);
      if (!t) throw std::runtime_error("no tensor " + name + " in the frames file");
      const torch::Tensor u8 = t->to(torch::kUInt8).contiguous();
      std::vector<cv::Mat> cams;
      for (int64_t i = 0; i < u8.size(0); ++i)
        cams.push_back(cv::Mat(int(h), int(w), CV_8UC3, u8[i].data_ptr<uint8_t>()).clone());
      c10::InferenceMode guard;
      if (cmd == "infer_parity") {
        std::string out;
        in >> out;
        std::vector<torch::Tensor> disp;
        for (const cv::Mat& m : cams) disp.push_back(model->infer(m, ColorOrder::kRGB, false).disp);
        Checkpoint ckpt;
        ckpt.tensors.emplace_back("disp_0", torch::cat(disp, 0).contiguous());
        ckpt.save(out);
        reply("\"ok\": true");
      } else {
        int reps = 0;
        in >> reps;
        const auto ms = time_ms(
            reps, [&](int i) { model->infer(cams[i % cams.size()], ColorOrder::kRGB, false); });
        reply("\"ms\": " + json_list(ms));
      }
    } else if (cmd == "profile") {
      int64_t w = 0, h = 0;
      int reps = 0;
      std::string out;
      in >> w >> h >> reps >> out;
      const torch::Tensor x = frames_at(w, h);
      c10::InferenceMode guard;
      for (int i = 0; i < 2; ++i) model->forward(x.narrow(0, i % x.size(0), 1));
      {
        torch::autograd::profiler::RecordProfile profile(out);
        for (int i = 0; i < reps; ++i) model->forward(x.narrow(0, i % x.size(0), 1));
      }
      reply("\"ok\": true");
    } else if (cmd == "conv") {
      int64_t cin = 0, cout = 0, h = 0, w = 0, k = 3;
      int reps = 0;
      std::string fmt;
      in >> cin >> cout >> h >> w >> k >> reps >> fmt;
      torch::manual_seed(0);
      torch::Tensor x = torch::randn({1, cin, h, w});
      torch::Tensor wt = torch::randn({cout, cin, k, k}) * (1.0 / std::sqrt(double(cin * k * k)));
      torch::Tensor b = torch::randn({cout});
      if (fmt == "cl") {
        x = x.contiguous(at::MemoryFormat::ChannelsLast);
        wt = wt.contiguous(at::MemoryFormat::ChannelsLast);
      }
      c10::InferenceMode guard;
      const auto ms = time_ms(reps, [&](int) { torch::conv2d(x, wt, b, 1, (k - 1) / 2); });
      reply("\"ms\": " + json_list(ms));
    } else if (cmd == "deform") {
      int64_t b = 0, c = 0, h = 0, w = 0, g = 0;
      int reps = 0;
      std::string mode;
      in >> b >> c >> h >> w >> g >> reps >> mode;
      torch::manual_seed(0);
      const torch::Tensor x = torch::randn({b, c, h, w});
      const torch::Tensor off = 1.5 * torch::randn({b, 2 * g * 9, h, w});
      const torch::Tensor wt = torch::randn({c, c, 3, 3}) * (1.0 / std::sqrt(double(c * 9)));
      const torch::Tensor bias = torch::randn({c}) * 0.1;
      const torch::Tensor gout = torch::randn({b, c, h, w});
      std::vector<double> ms;
      if (mode == "fwd") {
        torch::NoGradGuard no_grad;
        ms = time_ms(reps, [&](int) { deform_conv2d(x, off, wt, bias, 1, 1, 1); });
      } else {
        const torch::Tensor xg = x.clone().requires_grad_(true);
        const torch::Tensor og = off.clone().requires_grad_(true);
        const torch::Tensor wg = wt.clone().requires_grad_(true);
        const torch::Tensor bg = bias.clone().requires_grad_(true);
        ms = time_ms(reps, [&](int) {
          for (const auto* t : {&xg, &og, &wg, &bg}) {
            if (t->grad().defined()) t->mutable_grad().zero_();
          }
          (deform_conv2d(xg, og, wg, bg, 1, 1, 1) * gout).sum().backward();
        });
      }
      reply("\"ms\": " + json_list(ms));
    } else if (cmd == "train") {
      int reps = 0;
      in >> reps;
      if (!trainer) {
        TrainerConfig cfg;
        cfg.card.width = 320;
        cfg.card.height = 96;
        cfg.objective.use_dfa = true;
        cfg.objective.use_vda = true;
        cfg.cross_view_warmup = 0;
        torch::manual_seed(0);
        trainer = std::make_unique<Trainer>(cfg);
        train_batch = rcvc_bench::synthetic_batch(4, 96, 320);
      }
      double loss = 0;
      const auto ms =
          time_ms(reps, [&](int) { loss = trainer->step(train_batch, 0).total.item<double>(); });
      reply("\"ms\": " + json_list(ms) + ", \"loss\": " + std::to_string(loss));
    } else {
      throw std::runtime_error("unknown command '" + cmd + "'");
    }
  }
};

int serve() {
  Server server;
  std::string line;
  while (std::getline(std::cin, line)) {
    if (line.empty()) continue;
    if (line == "quit") break;
    try {
      server.handle(line);
    } catch (const std::exception& e) {
      reply("\"error\": " + json_str(e.what()));
    }
  }
  return 0;
}

int vda(const std::string& variant, int64_t n, int reps) {
  torch::manual_seed(0);
  // A road-like cloud spread over the grid, and a perturbed copy (the warped source).
  torch::Tensor base = torch::randn({1, 3, n}) * torch::tensor({8.0f, 1.5f, 15.0f}).view({1, 3, 1});
  base.select(1, 2).add_(20.0);
  const torch::Tensor pt = base.clone().requires_grad_(true);
  const torch::Tensor ps = (base + 0.3 * torch::randn_like(base)).requires_grad_(true);
  const VoxelGridConfig cfg;
  const bool ref = variant == "reference";
  if (!ref && variant != "fast") throw std::runtime_error("vda fast|reference");
  const long before = rcvc_bench::vm_hwm_kb();
  double loss = 0;
  const auto ms = time_ms(
      reps,
      [&](int) {
        if (pt.grad().defined()) pt.mutable_grad().zero_();
        if (ps.grad().defined()) ps.mutable_grad().zero_();
        torch::Tensor l = ref ? vda_loss_reference(pt, ps, cfg) : vda_loss(pt, ps, cfg);
        l.backward();
        loss = l.item<double>();
      },
      1);
  reply("\"ms\": " + json_list(ms) + ", \"hwm_before_kb\": " + std::to_string(before) +
        ", \"hwm_kb\": " + std::to_string(rcvc_bench::vm_hwm_kb()) +
        ", \"cells\": " + std::to_string(cfg.cells()) + ", \"loss\": " + std::to_string(loss));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  int threads = 0;
  std::vector<std::string> args;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--threads" && i + 1 < argc) {
      threads = std::stoi(argv[++i]);
    } else if (a == "--no-winograd") {
      // Every convolution's kernel chosen without oneDNN's Winograd one (the choices are the
      // process's, made on a size's first input: hence a flag of the process).
      switches().winograd_inference = false;
    } else {
      args.push_back(a);
    }
  }
  const int used = configure_threads(threads);
  try {
    if (!args.empty() && args[0] == "serve") {
      reply("\"ready\": true, \"threads\": " + std::to_string(used));
      return serve();
    }
    if (args.size() == 4 && args[0] == "vda") {
      return vda(args[1], std::stoll(args[2]), std::stoi(args[3]));
    }
  } catch (const std::exception& e) {
    reply("\"error\": " + json_str(e.what()));
    return 1;
  }
  std::fprintf(stderr,
               "usage: bench_speed serve [--threads N] [--no-winograd]\n"
               "       bench_speed vda fast|reference N REPS [--threads N]\n");
  return 2;
}
