#include "rcvc_depth/core/train/training_loop.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <sstream>
#include <vector>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/loss_plot.h"

namespace rcvc_depth {
namespace core {
namespace {

namespace fs = std::filesystem;

// The L2 norm of each weighted loss term's gradient with respect to DepthNet's
// parameters: which term steers the depth network (Adam follows the largest).
void gradient_report(Trainer& trainer, DataLoader& loader, const ObjectiveConfig& cfg,
                     int batches) {
  std::vector<torch::Tensor> params;
  for (auto& p : trainer.depth().encoder()->parameters()) params.push_back(p);
  for (auto& p : trainer.depth().decoder()->parameters()) params.push_back(p);
  trainer.depth().train(true);
  trainer.pose()->train(true);
  trainer.offset()->train(true);
  std::printf("gradient norm into DepthNet of each weighted term (value in brackets)\n\n");
  std::printf("| batch | L_ph | a L_sm | b L_RE | w_df L_DF | g L_VDA | w_pc L_pc | disp std |\n");
  std::printf("|---|---|---|---|---|---|---|---|\n");
  for (int b = 0; b < batches; ++b) {
    const TrainBatch tb = loader.get(0, size_t(b));
    Batch batch;
    batch.images = tb.images;
    batch.inputs = tb.inputs;
    batch.K = tb.K;
    const LossTerms L = compute_objective(trainer.depth(), trainer.pose(),
                                          cfg.use_dfa ? &trainer.offset() : nullptr, batch, cfg);
    auto norm = [&](const torch::Tensor& t, double w) {
      if (!t.requires_grad()) return std::string("-");
      double s = 0;
      for (const auto& g : torch::autograd::grad({t * w}, params, {}, true, false, true)) {
        if (g.defined()) s += g.pow(2).sum().item<double>();
      }
      char buf[64];
      std::snprintf(buf, sizeof(buf), "%.3g (%.3g)", std::sqrt(s), t.item<double>());
      return std::string(buf);
    };
    const double w_df = cfg.df_weight < 0 ? cfg.dfa_weight : cfg.df_weight;
    std::printf("| %d | %s | %s | %s | %s | %s | %s | %.4f |\n", b, norm(L.photometric, 1).c_str(),
                norm(L.smoothness, cfg.smoothness).c_str(), norm(L.re, cfg.dfa_weight).c_str(),
                norm(L.df, w_df).c_str(), norm(L.vda, cfg.vda_weight).c_str(),
                norm(L.pc, cfg.pc_weight).c_str(), L.disp.std().item<double>());
  }
}

// What log.csv says of the predicted depth of a batch (scale 0, the target frames): the
// share of pixels within 1 % of the depth floor (min_depth) or ceiling (max_depth), where a
// saturated sigmoid leaves no gradient; the 95th / 5th percentile ratio of the depth (a
// collapsed prediction has ~1) beside the ground truth's; and |t| of PoseNet over |t| of
// the known poses (the scale the relative depth settles at; -1 without poses).
struct DepthStats {
  double floor = 0, ceiling = 0, ratio = 0, gt_ratio = -1, t_ratio = -1;
};

DepthStats depth_stats(const LossTerms& L, const TrainBatch& batch, const ModelCard& card) {
  DepthStats d;
  const torch::Tensor depth = disp_to_depth(L.disp, card.min_depth, card.max_depth).second;
  d.floor = (depth < card.min_depth * 1.01).to(torch::kFloat64).mean().item<double>();
  d.ceiling = (depth > card.max_depth * 0.99).to(torch::kFloat64).mean().item<double>();
  const torch::Tensor flat = depth.flatten().to(torch::kFloat64);
  const torch::Tensor q = torch::quantile(
      flat.index(
          {torch::indexing::Slice(0, c10::nullopt, std::max<int64_t>(1, flat.numel() / 200000))}),
      torch::tensor({0.05, 0.95}, torch::kFloat64));
  d.ratio = q[1].item<double>() / q[0].item<double>();
  double gt = 0;
  int n = 0;
  for (double r : batch.gt_ratios) {
    if (r > 0) {
      gt += r;
      ++n;
    }
  }
  if (n > 0) d.gt_ratio = gt / n;
  double tp = 0, tt = 0;
  for (const auto& kv : L.posenet_poses) {
    auto it = batch.poses.find(kv.first);
    if (it == batch.poses.end()) continue;
    using torch::indexing::Slice;
    tp += kv.second.index({Slice(), Slice(0, 3), 3}).norm(2, 1).sum().item<double>();
    tt += it->second.index({Slice(), Slice(0, 3), 3}).norm(2, 1).sum().item<double>();
  }
  if (tt > 0) d.t_ratio = tp / tt;
  return d;
}

std::string hms(double s) {
  char buf[32];
  const long t = long(s);
  std::snprintf(buf, sizeof(buf), "%02ld:%02ld:%02ld", t / 3600, (t / 60) % 60, t % 60);
  return buf;
}

// The log's columns that losses.png plots (log.csv keeps them all).
const std::vector<std::string> kPlotted = {"step", "total", "photometric", "smoothness",
                                           "re",   "df",    "vda",         "pc"};

// log.csv's rows up to the resumed step (a run killed between two checkpoints trains the
// later steps again: their rows go, so that every step has one row), and the plotted
// columns of each.
std::vector<std::vector<double>> reread_log(const std::string& csv, int64_t step, bool lead) {
  std::vector<std::vector<double>> history;
  if (step <= 0 || !fs::exists(csv)) return history;
  std::ifstream in(csv);
  std::string line, kept;
  std::getline(in, line);
  kept = line + "\n";
  while (std::getline(in, line)) {
    std::vector<double> r;
    std::istringstream is(line);
    std::string cell;
    int col = 0;
    while (std::getline(is, cell, ',')) {
      if (col == 0 || (col >= 3 && col <= 9)) r.push_back(std::stod(cell));
      ++col;
    }
    if (r.size() == kPlotted.size() && r[0] <= step) {
      history.push_back(r);
      kept += line + "\n";
    }
  }
  in.close();
  if (lead) kitti::write_text_atomic(csv, kept);
  return history;
}

// The networks the run starts from: `init` (fine-tuning; its card sets the input size and
// architecture) unless a checkpoint is resumed.
std::unique_ptr<Checkpoint> initial_checkpoint(TrainingRunConfig& s) {
  if (s.init.empty() || (s.resume && fs::exists(s.out + "/checkpoint.rcvc"))) return nullptr;
  auto init = std::make_unique<Checkpoint>(Checkpoint::load(s.init));
  auto& card = s.trainer.card;
  card.num_layers = init->card.num_layers;
  card.width = init->card.width;
  card.height = init->card.height;
  card.min_depth = init->card.min_depth;
  card.max_depth = init->card.max_depth;
  card.focal_reference = init->card.focal_reference;
  return init;
}

DatasetConfig dataset_config(const TrainingRunConfig& s, bool known_poses) {
  DatasetConfig dc;
  dc.sources = parse_data_sources(s.data, s.split);
  dc.width = s.trainer.card.width;
  dc.height = s.trainer.card.height;
  dc.seed = s.trainer.seed;
  dc.gray_probability = s.gray_probability;
  dc.ground_truth_stats = true;
  // Known poses warp; otherwise they are read (when every drive has them) only to log
  // PoseNet's translation against the true one.
  dc.load_poses = known_poses;
  if (!known_poses) {
    bool all = true;
    for (const auto& src : dc.sources) {
      if (kitti::detect_layout(src.root) == kitti::DataLayout::kOdometry) continue;
      for (const auto& e : kitti::read_split(src.split_file))
        all = all && fs::exists(src.root + "/" + e.folder + "/poses.txt");
    }
    dc.load_poses = all;
  }
  return dc;
}

void load_initial_weights(Trainer& trainer, const Checkpoint& init, const TrainingRunConfig& s) {
  std::string list;
  for (const auto& p : trainer.load_weights(init)) list += (list.empty() ? "" : ", ") + p;
  const auto& card = s.trainer.card;
  std::printf("rcvc_train: initialised from %s (%s), %dx%d ResNet-%d\n", s.init.c_str(),
              list.c_str(), card.width, card.height, card.num_layers);
  if (!s.init_pose.empty()) {
    const Checkpoint pc = Checkpoint::load(s.init_pose);
    if (!pc.has_component("pose_encoder") || !pc.has_component("pose"))
      throw std::runtime_error(s.init_pose + ": no PoseNet in this checkpoint");
    load_module_state(*trainer.pose()->encoder, pc, "pose_encoder");
    load_module_state(*trainer.pose()->decoder, pc, "pose");
    std::printf("rcvc_train: PoseNet from %s\n", s.init_pose.c_str());
  }
  trainer.restore_step(0);
}

void export_networks(Trainer& trainer, const TrainingRunConfig& s, const Checkpoint* init) {
  if (!s.export_all) {
    trainer.depth().save(s.export_path, true);
    return;
  }
  Checkpoint all = trainer.checkpoint();
  if (init) {
    all.card = init->card;  // --export-only: the trained card (its step), metric as trained
  } else {
    all.card.extra.clear();
  }
  all.save(s.export_path, true);
}

// Every rank resumes from the same files (one machine, or --out on shared storage; a rank
// that could not would silently train from another step), then takes rank 0's weights.
void join_ranks(Distributed& dist, Trainer& trainer, const std::string& out) {
  const int rank = dist.rank(), world = dist.world_size();
  const double lead_step = dist.average({rank == 0 ? double(trainer.global_step()) * world : 0})[0];
  if (lead_step != double(trainer.global_step())) {
    throw std::runtime_error("rank " + std::to_string(rank) + " is at step " +
                             std::to_string(trainer.global_step()) + ", rank 0 at " +
                             std::to_string(int64_t(lead_step)) + ": every rank needs " + out +
                             "/checkpoint.rcvc to resume (shared storage)");
  }
  dist.broadcast(trainer.parameters());
  dist.broadcast(trainer.buffers());
  std::printf("rcvc_train: rank %d of %d joined (%s), %zu gradient tensors\n", rank, world,
              dist.backend().c_str(), trainer.parameters().size());
}

// One step's logged values, averaged over the ranks: the loss terms, the stop request (a
// SIGINT on any rank stops them all after this same step), the depth's statistics.
std::vector<double> step_values(const LossTerms& L, const DepthStats& ds, bool stop) {
  return {L.total.item<double>(),
          L.photometric.item<double>(),
          L.smoothness.item<double>(),
          L.re.item<double>(),
          L.df.item<double>(),
          L.vda.item<double>(),
          L.pc.item<double>(),
          L.dfa.item<double>(),
          stop ? 1.0 : 0.0,
          L.pose.item<double>(),
          ds.floor,
          ds.ceiling,
          ds.ratio,
          ds.gt_ratio,
          ds.t_ratio};
}

std::string csv_row(int64_t step, int epoch, double lr, const std::vector<double>& v,
                    double seconds) {
  char line[512];
  std::snprintf(line, sizeof(line),
                "%ld,%d,%.3g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.2f,%.6g,%.5f,%.5f,%.4g,"
                "%.4g,%.4g\n",
                static_cast<long>(step), epoch, lr, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7],
                seconds, v[9], v[10], v[11], v[12], v[13], v[14]);
  return line;
}

void print_progress(bool tty, int64_t step, int64_t total, int epoch, const std::vector<double>& v,
                    double rate, int log_every) {
  const double eta = (total - step) / std::max(rate, 1e-9);
  if (tty) {
    const int width = 30, done = int(width * double(step) / total);
    std::printf("\r[%s%s] %ld/%ld ep %d loss %.4f floor %.1f%% p95/p5 %.1f %.2f it/s ETA %s ",
                std::string(done, '#').c_str(), std::string(width - done, '-').c_str(),
                static_cast<long>(step), static_cast<long>(total), epoch, v[0], 100 * v[10], v[12],
                rate, hms(eta).c_str());
  } else if (step % log_every == 0 || step == total) {
    std::printf(
        "step %ld/%ld epoch %d loss %.4f (ph %.4f re %.4f df %.4f vda %.4f pose %.4f) floor "
        "%.2f%% ceiling %.2f%% depth p95/p5 %.2f (gt %.2f) t/t_true %.3f %.2f it/s ETA %s\n",
        static_cast<long>(step), static_cast<long>(total), epoch, v[0], v[1], v[3], v[4], v[5],
        v[9], 100 * v[10], 100 * v[11], v[12], v[13], v[14], rate, hms(eta).c_str());
  }
  std::fflush(stdout);
}

// The loop: a step a batch until `total` steps or a stop; log.csv, the step trace,
// checkpoints every checkpoint_every steps and the kept steps. True when it was stopped.
bool train_steps(Trainer& trainer, DataLoader& loader, Distributed* dist,
                 const TrainingRunConfig& s, int64_t total, const std::atomic<bool>& stop_flag) {
  const int rank = dist ? dist->rank() : 0;
  const bool lead = rank == 0;  // logs, plots and writes checkpoints
  const bool known_poses = s.pose_source == "dataset";
  std::ofstream trace;
  if (!s.step_trace.empty()) trace.open(s.step_trace, std::ios::trunc);
  const std::vector<torch::Tensor> params = trainer.parameters(), buffers = trainer.buffers();
  std::function<void()> average;
  if (dist) {
    average = [&]() {
      dist->average_gradients(params);
      dist->broadcast(buffers);  // batch-norm statistics follow rank 0 (as DDP does)
    };
  }
  const int64_t per_epoch = static_cast<int64_t>(loader.batches_per_epoch());
  const std::string csv = s.out + "/log.csv";
  std::vector<std::vector<double>> history = reread_log(csv, trainer.global_step(), lead);
  std::ofstream log;
  if (lead) log.open(csv, trainer.global_step() > 0 ? std::ios::app : std::ios::trunc);
  if (lead && trainer.global_step() == 0) {
    log << "step,epoch,lr,total,photometric,smoothness,re,df,vda,pc,dfa,seconds,pose,"
           "floor_share,ceiling_share,depth_p95_p5,gt_p95_p5,t_ratio\n";
  }
  const bool tty = ::isatty(::fileno(stdout));
  const auto t0 = std::chrono::steady_clock::now();
  const int64_t start = trainer.global_step();
  auto checkpoint = [&]() {
    if (!lead) return;
    trainer.save(s.out);
    plot_losses(history, kPlotted, s.out + "/losses.png");
    if (s.keep_every > 0 && trainer.global_step() % s.keep_every == 0) {
      char name[32];
      std::snprintf(name, sizeof(name), "step_%06ld.rcvc", long(trainer.global_step()));
      fs::create_directories(s.out + "/steps");
      trainer.checkpoint().save(s.out + "/steps/" + name, true);
    }
  };
  bool stop = false;
  while (trainer.global_step() < total && !stop) {
    const int64_t step = trainer.global_step();
    const int epoch = static_cast<int>(step / per_epoch);
    const TrainBatch batch = loader.get(epoch, static_cast<size_t>(step % per_epoch));
    const LossTerms L = trainer.step(batch, epoch, average, known_poses ? &batch.poses : nullptr);
    std::vector<double> v =
        step_values(L, depth_stats(L, batch, trainer.depth().card()), stop_flag);
    const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double local_total = v[0];
    if (dist) v = dist->average(v);  // the logged losses are the global batch's
    stop = v[8] > 0;
    if (trace.is_open()) {
      trace << step + 1 << ' ' << rank << ' ' << local_total << ' ' << v[0] << ' '
            << tensors_hash(params) << ' ' << tensors_hash(buffers);
      for (size_t i : batch.indices) trace << ' ' << i;
      trace << '\n';
      trace.flush();
    }
    for (double x : v) {
      if (!std::isfinite(x))
        throw std::runtime_error("a loss became non-finite at step " + std::to_string(step));
    }
    if (lead) {
      log << csv_row(step + 1, epoch, trainer.learning_rate(epoch), v, el);
      log.flush();
      const double rate = (trainer.global_step() - start) / std::max(el, 1e-9);
      print_progress(tty, trainer.global_step(), total, epoch, v, rate, s.log_every);
    }
    history.push_back({double(step + 1), v[0], v[1], v[2], v[3], v[4], v[5], v[6]});
    if (trainer.global_step() % s.checkpoint_every == 0) checkpoint();
  }
  checkpoint();
  return stop;
}

}  // namespace

void run_training(TrainingRunConfig& s, const std::atomic<bool>& stop_flag) {
  auto& card = s.trainer.card;
  const std::unique_ptr<Checkpoint> init = initial_checkpoint(s);
  const bool known_poses = s.pose_source == "dataset";
  card.metric = known_poses;  // warped with metric poses: the depth is in metres
  card.depth_scale = 1.0;
  if (s.focal_reference >= 0) {
    card.focal_reference = s.focal_reference;
  } else if (!init && s.resume && fs::exists(s.out + "/checkpoint.rcvc")) {
    card.focal_reference = Checkpoint::load(s.out + "/checkpoint.rcvc").card.focal_reference;
  }
  card.source = "rcvc_train";
  card.trained_on =
      s.trained_on.empty() ? ("self-supervised on " + s.data + " " + s.split) : s.trained_on;
  const DatasetConfig dc = dataset_config(s, known_poses);
  const KittiDataset dataset(dc);
  if (dc.sources.size() > 1) {
    const std::vector<size_t> counts = dataset.source_counts();
    for (size_t i = 0; i < counts.size(); ++i)
      std::printf("rcvc_train: %zu snippets an epoch from %s\n", counts[i],
                  dc.sources[i].root.c_str());
  }
  // Ranks join first: a bad address or a missing peer fails before any work.
  std::unique_ptr<Distributed> dist;
  if (s.dist.world_size > 1) dist = std::make_unique<Distributed>(s.dist, s.trainer.device);
  const int rank = dist ? dist->rank() : 0, world = dist ? dist->world_size() : 1;
  const bool lead = rank == 0;
  if (!lead) std::setvbuf(stdout, nullptr, _IOLBF, 0);
  DataLoader loader(dataset, s.batch_size, s.workers, s.trainer.seed, true, rank, world);
  Trainer trainer(s.trainer);
  if (init) load_initial_weights(trainer, *init, s);
  if (s.export_only) {
    export_networks(trainer, s, init.get());
    std::printf("rcvc_train: exported %s from %s\n", s.export_path.c_str(), s.init.c_str());
    return;
  }
  if (lead) fs::create_directories(s.out);
  if (s.resume && trainer.resume(s.out) && lead) {
    std::printf("rcvc_train: resumed from %s/checkpoint.rcvc at step %ld\n", s.out.c_str(),
                static_cast<long>(trainer.global_step()));
  }
  if (dist) join_ranks(*dist, trainer, s.out);
  if (s.gradient_report > 0) {
    gradient_report(trainer, loader, s.trainer.objective, s.gradient_report);
    return;
  }
  const int64_t per_epoch = static_cast<int64_t>(loader.batches_per_epoch());
  int64_t total = per_epoch * s.epochs;
  if (s.max_steps > 0) total = std::min(total, s.max_steps);
  std::printf(
      "rcvc_train: %zu snippets, %ld steps/epoch, %ld steps, %dx%d, batch %d x %d ranks, %d "
      "threads, DFA %s, VDA %s, PC %s\n",
      dataset.size(), static_cast<long>(per_epoch), static_cast<long>(total), card.width,
      card.height, s.batch_size, world, int(at::get_num_threads()),
      s.trainer.objective.use_dfa ? "on" : "off", s.trainer.objective.use_vda ? "on" : "off",
      s.trainer.objective.use_pc ? "on" : "off");
  const bool stopped = train_steps(trainer, loader, dist.get(), s, total, stop_flag);
  if (!lead) return;
  if (stopped)
    std::printf("\nrcvc_train: interrupted; checkpoint saved at step %ld\n",
                static_cast<long>(trainer.global_step()));
  if (!s.export_path.empty() && !stopped) {
    export_networks(trainer, s, nullptr);
    std::printf("\nrcvc_train: exported %s\n", s.export_path.c_str());
  }
  std::printf("\nrcvc_train: done at step %ld; %s/checkpoint.rcvc, log.csv, losses.png\n",
              static_cast<long>(trainer.global_step()), s.out.c_str());
}

}  // namespace core
}  // namespace rcvc_depth
