// Self-supervised training of DepthNet + PoseNet + OffsetNet with the paper's objective:
// Adam, a step schedule (paper: 8e-5 for 10 epochs, then 8e-6 for 30), checkpoints
// (weights + optimiser state, committed together) and resume. Shared by rcvc_train and online
// adaptation.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "rcvc_depth/core/train/dataset.h"
#include "rcvc_depth/core/train/objective.h"

namespace rcvc_depth {
namespace core {

struct TrainerConfig {
  ModelCard card;  // architecture (num_layers), training size (width, height), depth range
  double learning_rate = 8e-5;
  int lr_step_epochs = 10;  // epochs before the rate drops
  double lr_decay = 0.1;    // factor applied then (8e-5 -> 8e-6)
  ObjectiveConfig objective;
  // Steps trained with L_ph + L_sm only before DFA / VDA / L_pc join. From scratch (no
  // ImageNet weights) the cross-view terms early on pull DepthNet to the trivial constant
  // disparity (L_DF -> 0 with constant features); a photometric warm-up avoids it.
  int64_t cross_view_warmup = 0;
  uint64_t seed = 0;
  torch::Device device = torch::kCPU;
  // Which networks the optimiser updates: any of "encoder", "decoder" (DepthNet),
  // "pose" (PoseNet), "offset" (OffsetNet); empty: all. The others are frozen: no
  // gradient is computed for them and their batch norm stays in eval mode (its running
  // statistics do not move).
  std::vector<std::string> train_parts;  // parse_train_parts("encoder, decoder")
  // Batch norm keeps its running statistics (eval mode) while training: for online
  // adaptation, where a batch is one window and batch statistics would be noise.
  bool freeze_batch_norm = false;
  // > 0: the disparity heads start at the sigmoid value giving this depth (model units),
  // instead of Monodepth2's 0.5 (depth ~0.2 with the 0.1..100 range). Adam moves a bias
  // by about the learning rate per step, so from 0.5 a metric scene (10-50 m: sigmoid
  // logits -5 to -7) is thousands of steps away; see docs/training.md.
  double init_depth = 0;
};

// A copy of every parameter and buffer of the trainer's networks (the guard's "last good
// weights" of online adaptation).
struct TrainerState {
  std::vector<torch::Tensor> tensors;
  int64_t step = 0;
};

// "encoder, decoder,,pose" -> {"encoder", "decoder", "pose"}: the parts to train as the
// tools' --train-parts and the adaptation nodelet's ~train_parts give them (commas, blanks
// around items trimmed, empty items dropped). Throws std::invalid_argument naming an
// unknown part (the parts: encoder, decoder, pose, offset).
std::vector<std::string> parse_train_parts(const std::string& list);

class Trainer {
 public:
  explicit Trainer(const TrainerConfig& config);

  // One optimiser step on a batch; returns the loss terms (detached). `after_backward`
  // (optional) runs between backward and the optimiser step: data-parallel training
  // averages the gradients there.
  // `poses` (optional): frame id -> T target -> source to use instead of PoseNet's.
  LossTerms step(const TrainBatch& batch, int epoch,
                 const std::function<void()>& after_backward = {},
                 const std::map<int, torch::Tensor>* poses = nullptr);

  // The objective on a batch with the current weights, networks in eval mode, no
  // gradient: the consistency of the model on these frames. `memo` (optional): outputs
  // on frames seen before with these weights (compute_objective); the caller clears it
  // when the weights change.
  LossTerms evaluate(const TrainBatch& batch, const std::map<int, torch::Tensor>* poses = nullptr,
                     ForwardMemo* memo = nullptr);

  // Snapshot and restore of all weights; restore also clears the optimiser's moments
  // (they belong to the trajectory being undone).
  TrainerState state() const;
  // The same into `state`, reusing its tensors when it already holds this model's
  // (no allocation: online adaptation takes one after every kept step).
  void state_into(TrainerState* state) const;
  void restore(const TrainerState& state);

  // Loads the networks a checkpoint has ("encoder" and "depth" required; "pose_encoder" +
  // "pose" and "offset" when present) and its step. Returns the components loaded.
  std::vector<std::string> load_weights(const Checkpoint& ckpt);
  // A checkpoint of every network, the card with step, epoch and seed. copy = false: the
  // checkpoint refers to the live weights (save it before the next step).
  Checkpoint checkpoint(bool copy = true) const;

  // Every trained parameter (the optimiser's order) and every buffer (batch-norm
  // statistics) of the three networks.
  std::vector<torch::Tensor> parameters() const;
  std::vector<torch::Tensor> buffers();

  // <dir>/checkpoint.rcvc (all networks, card with step and epoch) and the optimiser
  // state <dir>/optimizer_step<step>_<pid>_<ns>_<n>.pt, committed together: the optimiser file
  // is written and fsynced first, then checkpoint.rcvc (naming it and its size in the
  // card) replaces the old one by one rename; the optimiser files it no longer names are
  // removed after. A failed or killed save leaves the previous pair as it was.
  void save(const std::string& dir) const;
  // Loads checkpoint.rcvc and the optimiser state it names (a checkpoint of before that
  // names none: <dir>/optimizer.pt when present); a named state that is missing or of
  // another size is a CheckpointError. Returns false when there is nothing to resume.
  bool resume(const std::string& dir);
  // The optimiser (its moments and step counts: the tests check a resumed pair).
  const torch::optim::Adam& optimizer() const { return *optimizer_; }

  int64_t global_step() const { return step_; }
  // Restarts the step count (fine-tuning from another run's weights: --init).
  void restore_step(int64_t step) { step_ = step; }
  void set_learning_rate(double lr) { config_.learning_rate = lr; }
  int epoch() const { return epoch_; }
  double learning_rate(int epoch) const;

  DepthModel& depth() { return *depth_; }
  PoseNet& pose() { return pose_; }
  OffsetNet& offset() { return offset_; }
  const TrainerConfig& config() const { return config_; }

 private:
  TrainerConfig config_;
  std::unique_ptr<DepthModel> depth_;
  PoseNet pose_{nullptr};
  OffsetNet offset_{nullptr};
  std::unique_ptr<torch::optim::Adam> optimizer_;
  std::vector<torch::nn::Module*> modules() const;  // encoder, decoder, pose, offset
  void set_mode(bool training);

  int64_t step_ = 0;
  int epoch_ = 0;
};

}  // namespace core
}  // namespace rcvc_depth
