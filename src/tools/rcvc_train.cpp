// rcvc_train: self-supervised training of DepthNet + PoseNet + OffsetNet on a KITTI raw
// layout folder (real KITTI or rcvc_synth output) with the paper's objective.
// Data-parallel over processes and machines with --world-size/--rank/--master (or
// WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT): see core/distributed.h.
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/camera.h"
#include "rcvc_depth/core/cli.h"
#include "rcvc_depth/core/distributed.h"
#include "rcvc_depth/core/synth/kitti_writer.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/trainer.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

namespace {

std::atomic<bool> g_stop{false};
void on_sigint(int) { g_stop = true; }

struct Settings {
  std::string data, split = "splits/synthetic/train_files.txt", out = "train_out", trained_on;
  std::string export_path;
  bool export_all = false, export_only = false;
  int batch_size = 4, workers = 2, epochs = 40, threads = 0, checkpoint_every = 500;
  int keep_every = 0;  // steps between kept copies <out>/steps/step_NNNNNN.rcvc (0: none)
  int64_t max_steps = 0;
  int log_every = 50;
  bool resume = false;
  int gradient_report = 0;  // batches; 0: train
  TrainerConfig trainer;
  DistributedConfig dist = distributed_from_env({});
  std::string master;        // HOST:PORT, overrides MASTER_ADDR / MASTER_PORT
  double dist_timeout = 60;  // seconds
  double bucket_mb = 25;
  std::string step_trace;               // per-rank trace of every step (tests)
  std::string pose_source = "posenet";  // posenet | dataset
  std::string init;                     // checkpoint to start from (fine-tuning)
  std::string init_pose;                // PoseNet from this checkpoint instead
  std::string train_parts;              // comma list; empty: every network
  double gray_probability = 0;
};

// The option table (--help is generated from it; every option can be a config line).
void add_options(cli::Parser& p, Settings& s) {
  auto& t = s.trainer;
  auto& o = t.objective;
  p.text("data", &s.data, "dataset root, KITTI raw or odometry layout (required); several mixed: "
       "\"ROOT[#SPLIT][=WEIGHT], ...\" (WEIGHT: share of each epoch's snippets)")
      .text("split", &s.split, "split file of raw-layout roots, relative to the root or absolute")
      .number("gray", &s.gray_probability, "probability that an augmented input is gray (a gray "
       "camera; the losses keep the recorded frames)")
      .text("out", &s.out, "output folder: checkpoints, log.csv, losses.png")
      .number("width", &t.card.width, "training width (multiple of 32, >= 64)")
      .number("height", &t.card.height, "training height (multiple of 32, >= 64)")
      .number("num-layers", &t.card.num_layers, "ResNet depth of the encoders: 18, 34, 50")
      .number("batch-size", &s.batch_size, "snippets per batch")
      .number("workers", &s.workers, "data loading threads")
      .number("threads", &s.threads, "torch intra-op threads (0: all cores)")
      .number("learning-rate", &t.learning_rate, "Adam learning rate of the first stage")
      .number("lr-step-epochs", &t.lr_step_epochs, "epochs before the learning rate drops")
      .number("lr-decay", &t.lr_decay, "factor of the drop (8e-5 -> 8e-6)")
      .number("epochs", &s.epochs, "epochs to train")
      .number("max-steps", &s.max_steps, "stop after this many steps in all (0: no limit)")
      .number("seed", &t.seed, "seed of weights, data order and augmentation")
      .number("checkpoint-every", &s.checkpoint_every, "steps between checkpoints")
      .number("log-every", &s.log_every, "steps between log lines when not on a terminal")
      .number("keep-every", &s.keep_every, "also keep every network of each N-th step's checkpoint as "
       "<out>/steps/step_NNNNNN.rcvc, fp16 (validation curves, picking the best; 0: none)")
      .number("smoothness", &o.smoothness, "alpha, weight of L_sm")
      .number("dfa-weight", &o.dfa_weight, "beta, weight of L_DFA")
      .number("df-weight", &o.df_weight, "weight of L_DF (-1: beta, as the paper)")
      .number("vda-weight", &o.vda_weight, "gamma, weight of L_VDA (paper: 0.05)")
      .number("pc-weight", &o.pc_weight, "weight of L_pc with --pc-loss")
      .number("cross-view-warmup", &t.cross_view_warmup, "steps before L_DF/VDA/PC join (OffsetNet learns L_RE meanwhile)")
      .flag("no-dfa", &o.use_dfa, "train without the DFA loss", false)
      .flag("no-vda", &o.use_vda, "train without the VDA loss", false)
      .flag("pc-loss", &o.use_pc, "point-cloud alignment instead of VDA")
      .flag("no-automask", &o.automask, "disable auto-masking", false)
      .number("voxels-x", &o.voxel.nx, "VDA voxels along camera x")
      .number("voxels-y", &o.voxel.ny, "VDA voxels along camera y (vertical)")
      .number("voxels-z", &o.voxel.nz, "VDA voxels along camera z")
      .number("vda-smoothing", &o.voxel.smoothing, "VDA additive smoothing, in mean points per voxel of frame t")
      .flag("plain-df", &o.normalise_df, "L_DF as the paper's plain squared error (not variance-normalised)", false)
      .choice("pose-source", &s.pose_source, {"posenet", "dataset"}, "poses that warp the source frames: posenet (relative depth, the "
       "paper's setting) or dataset (each drive's poses.txt: metric depth, card metric)")
      .number("pose-supervision", &o.pose_supervision, "with --pose-source dataset: weight of PoseNet's regression onto "
       "the known poses (PoseNet is trained beside, for online adaptation without TF)")
      .number("pose-rotation-weight", &o.pose_rotation_weight, "weight of the rotation entries against the translation in PoseNet's regression "
       "(1: equal; 10 lets PoseNet learn the yaw, docs/training.md)")
      .number("init-depth", &t.init_depth, "the disparity heads start at this depth (0: Monodepth2's sigmoid 0.5, "
       "depth ~0.2)")
      .text("init", &s.init, "start from this checkpoint's networks (fine-tuning; its card sets the input "
       "size and architecture); ignored when --resume finds a checkpoint")
      .text("init-pose", &s.init_pose, "with --init: PoseNet from this checkpoint instead (a DepthNet of one run with the "
       "PoseNet of another)")
      .text("train-parts", &s.train_parts, "comma list of the networks trained: encoder, decoder (DepthNet), pose, "
       "offset (default: all)")
      .text("trained-on", &s.trained_on, "text for the model card")
      .flag("resume", &s.resume, "continue from <out>/checkpoint.rcvc")
      .flag("freeze-batch-norm", &t.freeze_batch_norm, "batch norm keeps its running statistics "
       "(eval mode) while training")
      .number("gradient-report", &s.gradient_report, "instead of training: on this many batches, print each weighted loss "
       "term's gradient norm into DepthNet (with --resume: of the checkpoint)")
      .text("export", &s.export_path, "after training, write the depth model (fp16) here")
      .flag("export-all", &s.export_all, "--export writes every network (DepthNet, PoseNet, OffsetNet: what online "
       "adaptation needs), not DepthNet alone")
      .flag("export-only", &s.export_only, "no training: write --init's networks to --export (fp16; with "
       "--export-all every network) and stop")
      .number("world-size", &s.dist.world_size, "processes training together (env WORLD_SIZE)")
      .number("rank", &s.dist.rank, "this process's rank, 0 .. world-size - 1 (env RANK)")
      .text("master", &s.master, "HOST:PORT of rank 0's rendezvous (env MASTER_ADDR, MASTER_PORT)")
      .number("dist-timeout", &s.dist_timeout, "seconds a rank waits for the others before failing")
      .number("bucket-mb", &s.bucket_mb, "gradient all-reduce bucket size, MiB")
      .text("step-trace", &s.step_trace, "write, per rank, each step's loss, weights hash and samples here");
}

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

// Loss curves on a log scale, one colour per term.
void plot(const std::vector<std::vector<double>>& rows, const std::vector<std::string>& names,
          const std::string& path) {
  const int W = 900, H = 420, L = 60, R = 160, T = 20, B = 40;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  if (rows.size() < 2) return;
  double lo = 1e9, hi = -1e9;
  for (const auto& r : rows) {
    for (size_t k = 1; k < r.size(); ++k) {
      if (r[k] > 0) {
        lo = std::min(lo, std::log10(r[k]));
        hi = std::max(hi, std::log10(r[k]));
      }
    }
  }
  if (!(hi > lo)) hi = lo + 1;
  const double x0 = rows.front()[0], x1 = std::max(rows.back()[0], x0 + 1);
  auto px = [&](double x) { return int(L + (W - L - R) * (x - x0) / (x1 - x0)); };
  auto py = [&](double v) { return int(T + (H - T - B) * (hi - std::log10(v)) / (hi - lo)); };
  const cv::Scalar colours[] = {{0, 0, 0},     {200, 0, 0},   {0, 150, 0},   {0, 0, 220},
                                {150, 0, 150}, {0, 150, 150}, {120, 120, 0}, {80, 80, 200}};
  cv::rectangle(img, {L, T}, {W - R, H - B}, cv::Scalar(180, 180, 180));
  for (size_t k = 1; k < names.size(); ++k) {
    const cv::Scalar c = colours[(k - 1) % 8];
    for (size_t i = 1; i < rows.size(); ++i) {
      if (rows[i - 1][k] > 0 && rows[i][k] > 0) {
        cv::line(img, {px(rows[i - 1][0]), py(rows[i - 1][k])}, {px(rows[i][0]), py(rows[i][k])}, c,
                 1, cv::LINE_AA);
      }
    }
    cv::putText(img, names[k], {W - R + 10, T + 18 * int(k)}, cv::FONT_HERSHEY_SIMPLEX, 0.45, c, 1);
  }
  char buf[64];
  std::snprintf(buf, sizeof(buf), "1e%.1f", hi);
  cv::putText(img, buf, {5, T + 10}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0});
  std::snprintf(buf, sizeof(buf), "1e%.1f", lo);
  cv::putText(img, buf, {5, H - B}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0});
  std::snprintf(buf, sizeof(buf), "step %.0f .. %.0f (log-scale losses)", x0, x1);
  cv::putText(img, buf, {L, H - 12}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0});
  synth::write_png_atomic(path, img);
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

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  Settings s;
  cli::Parser cli("rcvc_train", "--data DIR [--config FILE.yaml] [--option value ...]",
                  "Self-supervised training of DepthNet + PoseNet + OffsetNet with the paper's "
                  "objective.");
  add_options(cli, s);
  cli.config_file();
  if (const int rc = cli.parse(argc, argv); rc >= 0) return rc;
  try {
    if (s.data.empty()) throw std::invalid_argument("--data is required");
    if (s.pose_source != "dataset") s.trainer.objective.pose_supervision = 0;
    s.trainer.train_parts = cli::split_list(s.train_parts);
    if (s.export_only && (s.init.empty() || s.export_path.empty()))
      throw std::invalid_argument("--export-only needs --init and --export");
    if (!s.master.empty()) parse_master(s.master, &s.dist);
    s.dist.timeout = std::chrono::milliseconds(static_cast<int64_t>(s.dist_timeout * 1000));
    s.dist.bucket_bytes = static_cast<int64_t>(s.bucket_mb * (1 << 20));
    if (s.dist.world_size < 1 || s.dist.rank < 0 || s.dist.rank >= s.dist.world_size) {
      throw std::invalid_argument("need 0 <= --rank < --world-size");
    }
  } catch (const std::exception& e) {
    return cli.usage_error(e.what());
  }

  try {
    const int threads = configure_threads(s.threads);
    auto& card = s.trainer.card;
    std::unique_ptr<Checkpoint> init;
    if (!s.init.empty() && !(s.resume && fs::exists(s.out + "/checkpoint.rcvc"))) {
      init = std::make_unique<Checkpoint>(Checkpoint::load(s.init));
      card.num_layers = init->card.num_layers;
      card.width = init->card.width;
      card.height = init->card.height;
      card.min_depth = init->card.min_depth;
      card.max_depth = init->card.max_depth;
    }
    const bool known_poses = s.pose_source == "dataset";
    card.metric = known_poses;  // warped with metric poses: the depth is in metres
    card.depth_scale = 1.0;
    card.source = "rcvc_train";
    card.trained_on =
        s.trained_on.empty() ? ("self-supervised on " + s.data + " " + s.split) : s.trained_on;
    DatasetConfig dc;
    dc.sources = parse_data_sources(s.data, s.split);
    dc.width = card.width;
    dc.height = card.height;
    dc.seed = s.trainer.seed;
    dc.gray_probability = s.gray_probability;
    dc.ground_truth_stats = true;
    // Known poses warp; otherwise they are read (when every drive has them) only to log
    // PoseNet's translation against the true one.
    dc.load_poses = known_poses;
    if (!known_poses) {
      bool all = true;
      for (const auto& src : dc.sources) {
        if (detect_layout(src.root) == DataLayout::kOdometry) continue;  // has poses.txt
        for (const auto& e : read_split(src.split_file))
          all = all && fs::exists(src.root + "/" + e.folder + "/poses.txt");
      }
      dc.load_poses = all;
    }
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
    const bool lead = rank == 0;  // logs, plots and writes checkpoints
    if (!lead) std::setvbuf(stdout, nullptr, _IOLBF, 0);
    DataLoader loader(dataset, s.batch_size, s.workers, s.trainer.seed, true, rank, world);
    Trainer trainer(s.trainer);
    if (init) {
      const std::vector<std::string> parts = trainer.load_weights(*init);
      std::string list;
      for (const auto& p : parts) list += (list.empty() ? "" : ", ") + p;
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
    if (s.export_only) {
      Checkpoint out = s.export_all ? trainer.checkpoint() : Checkpoint();
      if (!s.export_all) {
        trainer.depth().save(s.export_path, true);
      } else {
        out.card = init->card;  // the trained card (its step), metric as trained
        out.save(s.export_path, true);
      }
      std::printf("rcvc_train: exported %s from %s\n", s.export_path.c_str(), s.init.c_str());
      return 0;
    }
    if (lead) fs::create_directories(s.out);
    const bool resumed = s.resume && trainer.resume(s.out);
    if (resumed && lead) {
      std::printf("rcvc_train: resumed from %s/checkpoint.rcvc at step %ld\n", s.out.c_str(),
                  static_cast<long>(trainer.global_step()));
    }
    if (dist) {
      // Every rank resumes from the same files (one machine, or --out on shared storage);
      // a rank that could not would silently train from another step.
      const double lead_step = dist->average({lead ? double(trainer.global_step()) * world : 0})[0];
      if (lead_step != double(trainer.global_step())) {
        throw std::runtime_error("rank " + std::to_string(rank) + " is at step " +
                                 std::to_string(trainer.global_step()) + ", rank 0 at " +
                                 std::to_string(int64_t(lead_step)) + ": every rank needs " +
                                 s.out + "/checkpoint.rcvc to resume (shared storage)");
      }
      dist->broadcast(trainer.parameters());  // all start from rank 0's weights
      dist->broadcast(trainer.buffers());
      std::printf("rcvc_train: rank %d of %d joined (%s), %zu gradient tensors\n", rank, world,
                  dist->backend().c_str(), trainer.parameters().size());
    }
    if (s.gradient_report > 0) {
      gradient_report(trainer, loader, s.trainer.objective, s.gradient_report);
      return 0;
    }
    std::ofstream trace;
    if (!s.step_trace.empty()) trace.open(s.step_trace, std::ios::trunc);
    const std::vector<torch::Tensor> params = trainer.parameters();
    const std::vector<torch::Tensor> buffers = trainer.buffers();
    std::function<void()> average;
    if (dist) {
      average = [&]() {
        dist->average_gradients(params);
        dist->broadcast(buffers);  // batch-norm statistics follow rank 0 (as DDP does)
      };
    }
    const int64_t per_epoch = static_cast<int64_t>(loader.batches_per_epoch());
    int64_t total = per_epoch * s.epochs;
    if (s.max_steps > 0) total = std::min(total, s.max_steps);
    std::printf(
        "rcvc_train: %zu snippets, %ld steps/epoch, %ld steps, %dx%d, batch %d x %d ranks, %d "
        "threads, DFA %s, VDA %s, PC %s\n",
        dataset.size(), static_cast<long>(per_epoch), static_cast<long>(total), card.width,
        card.height, s.batch_size, world, threads, s.trainer.objective.use_dfa ? "on" : "off",
        s.trainer.objective.use_vda ? "on" : "off", s.trainer.objective.use_pc ? "on" : "off");

    const std::vector<std::string> names = {"step", "total", "photometric", "smoothness",
                                            "re",   "df",    "vda",         "pc"};
    const std::string csv = s.out + "/log.csv";
    std::vector<std::vector<double>> history;
    if (trainer.global_step() > 0 && fs::exists(csv)) {  // keep the curve across resumes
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
        if (r.size() == names.size() && r[0] <= trainer.global_step()) {
          history.push_back(r);
          kept += line + "\n";
        }
      }
      in.close();
      // Rows of steps after the checkpoint (a run killed between two checkpoints) are
      // trained again: they go, so that every step has one row.
      if (lead) {
        const std::string tmp = csv + ".tmp";
        std::ofstream(tmp, std::ios::trunc) << kept;
        fs::rename(tmp, csv);
      }
    }
    std::ofstream log;
    if (lead) log.open(csv, trainer.global_step() > 0 ? std::ios::app : std::ios::trunc);
    if (lead && trainer.global_step() == 0) {
      log << "step,epoch,lr,total,photometric,smoothness,re,df,vda,pc,dfa,seconds,pose,"
             "floor_share,ceiling_share,depth_p95_p5,gt_p95_p5,t_ratio\n";
    }
    std::signal(SIGINT, on_sigint);
    const bool tty = ::isatty(::fileno(stdout));
    const auto t0 = std::chrono::steady_clock::now();
    const int64_t start = trainer.global_step();
    auto checkpoint = [&]() {
      if (!lead) return;
      trainer.save(s.out);
      plot(history, names, s.out + "/losses.png");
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
      const DepthStats ds = depth_stats(L, batch, trainer.depth().card());
      const double el =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::vector<double> v = {L.total.item<double>(),
                               L.photometric.item<double>(),
                               L.smoothness.item<double>(),
                               L.re.item<double>(),
                               L.df.item<double>(),
                               L.vda.item<double>(),
                               L.pc.item<double>(),
                               L.dfa.item<double>(),
                               g_stop ? 1.0 : 0.0,
                               L.pose.item<double>(),
                               ds.floor,
                               ds.ceiling,
                               ds.ratio,
                               ds.gt_ratio,
                               ds.t_ratio};
      const double local_total = v[0];
      // The logged losses are the mean over the ranks (= the global batch's); a SIGINT on
      // any rank stops them all after this same step.
      if (dist) v = dist->average(v);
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
      char line[512];
      std::snprintf(
          line, sizeof(line),
          "%ld,%d,%.3g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.2f,%.6g,%.5f,%.5f,%.4g,%.4g,"
          "%.4g\n",
          static_cast<long>(step + 1), epoch, trainer.learning_rate(epoch), v[0], v[1], v[2], v[3],
          v[4], v[5], v[6], v[7], el, v[9], v[10], v[11], v[12], v[13], v[14]);
      if (lead) {
        log << line;
        log.flush();
      }
      history.push_back({double(step + 1), v[0], v[1], v[2], v[3], v[4], v[5], v[6]});
      const double rate = (trainer.global_step() - start) / std::max(el, 1e-9);
      const double eta = (total - trainer.global_step()) / std::max(rate, 1e-9);
      if (!lead) {
        // Other ranks stay quiet.
      } else if (tty) {
        const int width = 30, done = int(width * double(trainer.global_step()) / total);
        std::printf("\r[%s%s] %ld/%ld ep %d loss %.4f floor %.1f%% p95/p5 %.1f %.2f it/s ETA %s ",
                    std::string(done, '#').c_str(), std::string(width - done, '-').c_str(),
                    static_cast<long>(trainer.global_step()), static_cast<long>(total), epoch, v[0],
                    100 * v[10], v[12], rate, hms(eta).c_str());
        std::fflush(stdout);
      } else if (trainer.global_step() % s.log_every == 0 || trainer.global_step() == total) {
        std::printf(
            "step %ld/%ld epoch %d loss %.4f (ph %.4f re %.4f df %.4f vda %.4f pose %.4f) floor "
            "%.2f%% ceiling %.2f%% depth p95/p5 %.2f (gt %.2f) t/t_true %.3f %.2f it/s ETA %s\n",
            static_cast<long>(trainer.global_step()), static_cast<long>(total), epoch, v[0], v[1],
            v[3], v[4], v[5], v[9], 100 * v[10], 100 * v[11], v[12], v[13], v[14], rate,
            hms(eta).c_str());
        std::fflush(stdout);
      }
      if (trainer.global_step() % s.checkpoint_every == 0) checkpoint();
    }
    checkpoint();
    if (!lead) return 0;
    if (stop)
      std::printf("\nrcvc_train: interrupted; checkpoint saved at step %ld\n",
                  static_cast<long>(trainer.global_step()));
    if (!s.export_path.empty() && !stop) {
      if (s.export_all) {
        Checkpoint all = trainer.checkpoint();
        all.card.extra.clear();
        all.save(s.export_path, true);
      } else {
        trainer.depth().save(s.export_path, true);
      }
      std::printf("\nrcvc_train: exported %s\n", s.export_path.c_str());
    }
    std::printf("\nrcvc_train: done at step %ld; %s/checkpoint.rcvc, log.csv, losses.png\n",
                static_cast<long>(trainer.global_step()), s.out.c_str());
  } catch (const DistributedError& e) {
    std::fprintf(stderr, "\nrcvc_train: distributed training stopped: %s\n", e.what());
    return 3;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nrcvc_train: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
