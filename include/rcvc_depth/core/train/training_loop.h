// A training run, as rcvc_train runs it and a test or another tool can call it: the data
// (one dataset or several mixed), the networks (fresh, from a checkpoint, or resumed from
// <out>/checkpoint.rcvc), data-parallel ranks, the loop with its log.csv, loss plot,
// checkpoints and kept steps, and the export of the trained networks.
#pragma once

#include <atomic>
#include <cstdint>
#include <string>

#include "rcvc_depth/core/train/distributed.h"
#include "rcvc_depth/core/train/trainer.h"

namespace rcvc_depth {
namespace core {

struct TrainingRunConfig {
  // "ROOT[#SPLIT][=WEIGHT], ..." (train/dataset.h parse_data_sources); split: of raw roots.
  std::string data, split = "splits/synthetic/train_files.txt";
  std::string out = "train_out", trained_on;  // output folder; the model card's text
  std::string export_path;                    // after training, the model (fp16) goes here
  bool export_all = false;   // every network (what online adaptation needs), not DepthNet
  bool export_only = false;  // no training: write `init`'s networks to export_path
  int batch_size = 4, workers = 2, epochs = 40, checkpoint_every = 500;
  int keep_every = 0;  // steps between kept copies <out>/steps/step_NNNNNN.rcvc (0: none)
  int64_t max_steps = 0;
  int log_every = 50;  // steps between log lines when stdout is not a terminal
  bool resume = false;
  int gradient_report = 0;  // batches; instead of training, print each term's gradient norm
  double gray_probability = 0;
  TrainerConfig trainer;
  DistributedConfig dist;
  std::string step_trace;               // per-rank trace of every step (tests)
  std::string pose_source = "posenet";  // posenet | dataset
  // The card's focal_reference (fx / width the depth is predicted for; 0: none); < 0: the
  // --init checkpoint's, or the resumed checkpoint's (0 when starting fresh).
  double focal_reference = -1;
  std::string init;       // checkpoint to start from (fine-tuning)
  std::string init_pose;  // PoseNet from this checkpoint instead
};

// Runs the training (or the export / gradient report it asks for); `stop` set (SIGINT)
// ends it after the current step with a checkpoint. Prints progress to stdout. Throws
// std::exception (DistributedError when a rank is lost) on failure.
void run_training(TrainingRunConfig& cfg, const std::atomic<bool>& stop);

}  // namespace core
}  // namespace rcvc_depth
