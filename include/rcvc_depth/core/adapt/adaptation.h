// Online adaptation (no ROS): the training objective evaluated on a window of three
// successive frames (t-1, t, t+1) as a consistency signal, and optionally one optimiser
// step per window on the adapter's own copy of the networks, with
//  - a guard: every `holdout_every`-th window is never trained on; after each update the
//    objective on the latest such window is compared with its value at the last good
//    weights, and an update that makes it worse by more than `guard_threshold` (or gives
//    a non-finite loss) is rolled back;
//  - a hand-off: every `snapshot_every` accepted steps an inference copy of DepthNet goes
//    to the process-wide ModelRegistry (the depth nodelet picks it up between frames),
//    after one forward at the card's size that packs its convolutions' weights;
//  - checkpoints of every network, written atomically and named with step and time.
// The ROS nodelet and rcvc_adapt both drive this class; the loss is the trainer's.
#pragma once

#include <torch/torch.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <deque>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "rcvc_depth/core/train/trainer.h"

namespace rcvc_depth {
namespace core {

struct AdaptationConfig {
  std::string model_path;  // .rcvc: DepthNet required; PoseNet and OffsetNet when present
  torch::Device device = torch::kCPU;
  ObjectiveConfig objective;    // the training objective (DFA + VDA) by default
  bool use_given_poses = true;  // frame poses, when all three have one, instead of PoseNet
  // Factor on the given poses' translations to bring them into the model's depth units.
  // <= 0: automatic: 1 / depth_scale for a metric model card; for a relative-depth model
  // the median over the last windows of |t_PoseNet| / |t_given| (PoseNet knows the
  // model's units, the given poses know the direction and the rotation).
  double pose_scale = 0.0;

  // Successive windows share two frames: the networks' outputs on a frame are kept and
  // reused by the next windows while the weights stay the same (core/adapt/forward_memo.h).
  // false: every window runs all its forwards (the tests' and benches' reference).
  bool reuse_forwards = true;

  bool fine_tune = false;
  double learning_rate = 1e-5;
  std::vector<std::string> train_parts{"encoder", "decoder", "pose"};
  int steps_per_window = 1;
  double max_update_rate = 0.0;   // optimiser steps per second at most (0: no limit)
  int holdout_every = 4;          // window 0, n, 2n, ... are held out for the guard
  double guard_threshold = 0.05;  // relative worsening of the held-out objective tolerated
  // The depth guard: the reference frames of the first `anchor_frames` held-out windows
  // (never trained on) are kept with the offline model's depth on them. After an update
  // the adapted depth on them is compared with it: the mean |log(adapted / offline)| per
  // anchor (for a relative model, less the anchor's median: scale-free), the largest over
  // the anchors is the drift (0.1: about 10 % from the offline depth). An update that takes
  // it above `drift_limit` is rolled back; 0: no limit (the drift is still measured).
  double drift_limit = 0.0;
  int anchor_frames = 4;
  int snapshot_every = 5;         // accepted steps between hand-offs (0: never)
  std::string registry_key = "depth";
  int checkpoint_every = 0;  // accepted steps between checkpoints (0: on request only)
  std::string checkpoint_dir;
  bool resume = false;  // start from the newest loadable checkpoint in checkpoint_dir
  uint64_t seed = 0;
};

// A frame ready for the objective.
struct AdaptFrame {
  torch::Tensor image;                           // [1, 3, h, w] RGB in [0, 1] at the model's size
  torch::Tensor K;                               // [1, 4, 4] intrinsics at h x w
  std::optional<Eigen::Isometry3d> camera_pose;  // optical frame in a fixed frame (odom)
  double stamp = 0.0;
};

struct WindowResult {
  LossTerms terms;  // consistency with the weights the window arrived to (before any update)
  std::string pose_source;  // "posenet" or "given"
  bool held_out = false, updated = false, rolled_back = false, snapshot = false;
  double guard_before = std::nan(""), guard_after = std::nan("");  // held-out objective
  double drift = std::nan("");  // the depth guard's drift after this update
  int64_t step = 0;              // accepted optimiser steps so far (with any resumed ones)
  uint64_t weights_version = 0;  // registry version of the last hand-off (0: none yet)
  // eval_ms: the consistency; update_ms: the update (steps, guard, accept or roll back),
  // of which step_ms the optimiser steps.
  double eval_ms = 0.0, update_ms = 0.0, step_ms = 0.0;
  std::string checkpoint;  // written after this window
  std::string note;        // why no update, why a rollback
};

class OnlineAdapter {
 public:
  explicit OnlineAdapter(const AdaptationConfig& config);

  // An 8/16-bit or float image (1, 3 or 4 channels) and its intrinsics at its own size.
  AdaptFrame prepare(const cv::Mat& image, ColorOrder order, double fx, double fy, double cx,
                     double cy, double stamp = 0.0,
                     std::optional<Eigen::Isometry3d> camera_pose = std::nullopt) const;

  WindowResult process(const AdaptFrame& prev, const AdaptFrame& ref, const AdaptFrame& next);

  // The objective on a window without updating anything. use_poses: the frames' poses
  // (when all have one) instead of PoseNet.
  LossTerms evaluate(const AdaptFrame& prev, const AdaptFrame& ref, const AdaptFrame& next,
                     bool use_poses = true);

  // <checkpoint_dir>/adapt_step<step>_<UTC time>.rcvc, atomically; returns the path.
  std::string save_checkpoint();
  // The newest adapt_step*.rcvc in `dir` that loads; "" when none. `skipped` lists the
  // newer ones that did not load and why; `loaded` (optional) receives the checkpoint read.
  static std::string latest_checkpoint(const std::string& dir,
                                       std::vector<std::string>* skipped = nullptr,
                                       Checkpoint* loaded = nullptr);

  // A read-only inference copy of the current DepthNet (eval, batch norm folded).
  std::shared_ptr<DepthModel> snapshot() const;

  const ModelCard& card() const { return trainer_->depth().card(); }
  const std::vector<std::string>& loaded_components() const { return loaded_; }
  // The factor in use on given translations (NaN before the first automatic estimate).
  double pose_scale() const;
  const std::string& resumed_from() const { return resumed_from_; }
  // With resume: the newer checkpoints that were damaged and passed over, each with why.
  const std::vector<std::string>& resume_skipped() const { return resume_skipped_; }
  int64_t step() const { return trainer_->global_step(); }
  long rollbacks() const { return rollbacks_; }
  // The depth guard's drift at the kept weights (0 before the first kept update).
  double drift() const { return drift_; }
  size_t anchors() const { return anchors_.size(); }
  uint64_t weights_version() const { return weights_version_; }
  const AdaptationConfig& config() const { return config_; }
  Trainer& trainer() { return *trainer_; }
  // The outputs kept for the next windows (reuse_forwards); cleared whenever the adapter
  // changes the weights (a caller changing them through trainer() clears it too).
  // Clearing it by hand makes the next window compute everything.
  ForwardMemo& forward_memo() { return memo_; }

 private:
  struct Window {
    TrainBatch batch;
    std::map<int, torch::Tensor> poses;  // empty: PoseNet
  };
  Window make_window(const AdaptFrame& prev, const AdaptFrame& ref, const AdaptFrame& next,
                     bool use_poses);
  void handoff(std::shared_ptr<DepthModel> model = nullptr);
  // The drift of `model`'s depth on the anchors from the offline model's (AdaptationConfig).
  double depth_drift(DepthModel& model) const;
  ForwardMemo* memo() { return config_.reuse_forwards ? &memo_ : nullptr; }
  double update_pose_scale(const AdaptFrame& prev, const AdaptFrame& ref, const AdaptFrame& next,
                           const Eigen::Isometry3d& T_prev, const Eigen::Isometry3d& T_next);

  AdaptationConfig config_;
  std::unique_ptr<Trainer> trainer_;
  std::vector<std::string> loaded_;
  std::string resumed_from_;
  std::vector<std::string> resume_skipped_;
  ForwardMemo memo_;
  TrainerState last_good_;
  std::optional<Window> holdout_;
  double holdout_value_ = std::nan("");  // objective on holdout_ at last_good_
  long windows_ = 0, rollbacks_ = 0;
  int since_snapshot_ = 0, since_checkpoint_ = 0;
  uint64_t weights_version_ = 0;
  std::chrono::steady_clock::time_point last_update_{};
  bool updated_once_ = false;
  std::deque<double> scale_ratios_;  // |t_PoseNet| / |t_given| of the last windows
  std::shared_ptr<DepthModel> offline_;  // the weights adaptation started from (fine_tune)
  std::vector<torch::Tensor> anchors_, anchor_log_depth_;  // the offline log depth on them
  double drift_ = 0.0;
};

}  // namespace core
}  // namespace rcvc_depth
