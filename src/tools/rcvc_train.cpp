// rcvc_train: self-supervised training of DepthNet + PoseNet + OffsetNet with the paper's
// objective on KITTI raw / odometry folders (real KITTI, rcvc_synth or rcvc_bag_extract
// output), several mixed by weight. The run itself: core/train/training_loop.h.
// Data-parallel over processes and machines with --world-size/--rank/--master (or
// WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT): see core/train/distributed.h.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <string>

#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/distributed.h"
#include "rcvc_depth/core/train/training_loop.h"
#include "rcvc_depth/tools/cli.h"

using namespace rcvc_depth::core;
namespace cli = rcvc_depth::cli;

namespace {

std::atomic<bool> g_stop{false};
void on_sigint(int) { g_stop = true; }

// The run's settings and what only the command line has.
struct Settings : TrainingRunConfig {
  Settings() { dist = distributed_from_env({}); }
  int threads = 0;
  std::string master;        // HOST:PORT, overrides MASTER_ADDR / MASTER_PORT
  double dist_timeout = 60;  // seconds
  double bucket_mb = 25;
  std::string train_parts;  // comma list; empty: every network
};

// The option table (--help is generated from it; every option can be a config line).
void add_options(cli::Parser& p, Settings& s) {
  auto& t = s.trainer;
  auto& o = t.objective;
  p.text("data", &s.data,
         "dataset root, KITTI raw or odometry layout (required); several mixed: "
         "\"ROOT[#SPLIT][=WEIGHT], ...\" (WEIGHT: share of each epoch's snippets)")
      .text("split", &s.split, "split file of raw-layout roots, relative to the root or absolute")
      .number("gray", &s.gray_probability,
              "probability that an augmented input is gray (a gray "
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
      .number("keep-every", &s.keep_every,
              "also keep every network of each N-th step's checkpoint as "
              "<out>/steps/step_NNNNNN.rcvc, fp16 (validation curves, picking the best; 0: none)")
      .number("smoothness", &o.smoothness, "alpha, weight of L_sm")
      .number("dfa-weight", &o.dfa_weight, "beta, weight of L_DFA")
      .number("df-weight", &o.df_weight, "weight of L_DF (-1: beta, as the paper)")
      .number("vda-weight", &o.vda_weight, "gamma, weight of L_VDA (paper: 0.05)")
      .number("pc-weight", &o.pc_weight, "weight of L_pc with --pc-loss")
      .number("cross-view-warmup", &t.cross_view_warmup,
              "steps before L_DF/VDA/PC join (OffsetNet learns L_RE meanwhile)")
      .flag("no-dfa", &o.use_dfa, "train without the DFA loss", false)
      .flag("no-vda", &o.use_vda, "train without the VDA loss", false)
      .flag("pc-loss", &o.use_pc, "point-cloud alignment instead of VDA")
      .flag("no-automask", &o.automask, "disable auto-masking", false)
      .number("voxels-x", &o.voxel.nx, "VDA voxels along camera x")
      .number("voxels-y", &o.voxel.ny, "VDA voxels along camera y (vertical)")
      .number("voxels-z", &o.voxel.nz, "VDA voxels along camera z")
      .number("vda-smoothing", &o.voxel.smoothing,
              "VDA additive smoothing, in mean points per voxel of frame t")
      .flag("plain-df", &o.normalise_df,
            "L_DF as the paper's plain squared error (not variance-normalised)", false)
      .choice("pose-source", &s.pose_source, {"posenet", "dataset"},
              "poses that warp the source frames: posenet (relative depth, the "
              "paper's setting) or dataset (each drive's poses.txt: metric depth, card metric)")
      .number("pose-supervision", &o.pose_supervision,
              "with --pose-source dataset: weight of PoseNet's regression onto "
              "the known poses (PoseNet is trained beside, for online adaptation without TF)")
      .number("pose-rotation-weight", &o.pose_rotation_weight,
              "weight of the rotation entries against the translation in PoseNet's regression "
              "(1: equal; 10 lets PoseNet learn the yaw, docs/training.md)")
      .number("focal-reference", &s.focal_reference,
              "predict depth for a camera of this fx / width and scale it by each camera's "
              "(fx / width) / this (drives of many focal lengths; 0: off; < 0: --init's)")
      .number("init-depth", &t.init_depth,
              "the disparity heads start at this depth (0: Monodepth2's sigmoid 0.5, "
              "depth ~0.2)")
      .text("init", &s.init,
            "start from this checkpoint's networks (fine-tuning; its card sets the input "
            "size and architecture); ignored when --resume finds a checkpoint")
      .text("init-pose", &s.init_pose,
            "with --init: PoseNet from this checkpoint instead (a DepthNet of one run with the "
            "PoseNet of another)")
      .text("train-parts", &s.train_parts,
            "comma list of the networks trained: encoder, decoder (DepthNet), pose, "
            "offset (default: all)")
      .text("trained-on", &s.trained_on, "text for the model card")
      .flag("resume", &s.resume, "continue from <out>/checkpoint.rcvc")
      .flag("freeze-batch-norm", &t.freeze_batch_norm,
            "batch norm keeps its running statistics "
            "(eval mode) while training")
      .number("gradient-report", &s.gradient_report,
              "instead of training: on this many batches, print each weighted loss "
              "term's gradient norm into DepthNet (with --resume: of the checkpoint)")
      .text("export", &s.export_path, "after training, write the depth model (fp16) here")
      .flag("export-all", &s.export_all,
            "--export writes every network (DepthNet, PoseNet, OffsetNet: what online "
            "adaptation needs), not DepthNet alone")
      .flag("export-only", &s.export_only,
            "no training: write --init's networks to --export (fp16; with "
            "--export-all every network) and stop")
      .number("world-size", &s.dist.world_size, "processes training together (env WORLD_SIZE)")
      .number("rank", &s.dist.rank, "this process's rank, 0 .. world-size - 1 (env RANK)")
      .text("master", &s.master, "HOST:PORT of rank 0's rendezvous (env MASTER_ADDR, MASTER_PORT)")
      .number("dist-timeout", &s.dist_timeout, "seconds a rank waits for the others before failing")
      .number("bucket-mb", &s.bucket_mb, "gradient all-reduce bucket size, MiB")
      .text("step-trace", &s.step_trace,
            "write, per rank, each step's loss, weights hash and samples here");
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
    s.trainer.train_parts = parse_train_parts(s.train_parts);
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
    configure_threads(s.threads);
    std::signal(SIGINT, on_sigint);
    run_training(s, g_stop);
  } catch (const DistributedError& e) {
    std::fprintf(stderr, "\nrcvc_train: distributed training stopped: %s\n", e.what());
    return 3;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nrcvc_train: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
