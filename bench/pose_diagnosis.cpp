// pose_diagnosis: what a checkpoint's PoseNet gets wrong, on training batches of a
// KITTI-layout folder with poses.txt (docs/training.md, "PoseNet had learnt no rotation").
//   pose_diagnosis --model CKPT --data ROOT [--batches 4] [--overfit STEPS]
// Per batch (no augmentation, PoseNet in eval mode, the model's own depth of frame 0):
// - L_ph (SSIM + L1, auto-masked, the training loss at scale 0) of frames -1 and +1
//   warped with the known poses, PoseNet's, the known rotation with PoseNet's translation,
//   PoseNet's rotation with the known translation, and no motion;
// - the yaw (rotation about the camera's y axis) of frame -1, known and PoseNet's, per
//   sample, and PoseNet's on the mirrored pair;
// - L_ph after refining each sample's pose by Adam on L_ph alone (is the rotation visible?).
// --overfit N: then N Adam steps (1e-4) of PoseNet's regression on one batch of 8, with the
// rotation entries weighted 1 and 10, printing the mean yaw error.
#include <torch/torch.h>

#include <cmath>
#include <cstdio>
#include <string>

#include "bench_util.h"
#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/geometry/pose.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"

using namespace rcvc_depth::core;

namespace {

constexpr int64_t kBatch = 4;  // samples per diagnosed batch

// The command line's settings (the usage at the top of this file).
struct Settings {
  std::string model, data;
  int batches = 4, overfit = 0;
};

// Reads the options into *s; false (after saying why on stderr) for an unknown option or
// without --model and --data.
bool parse_options(int argc, char** argv, Settings* s) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&] { return rcvc_bench::option_value(argc, argv, &i, "pose_diagnosis"); };
    if (a == "--model")
      s->model = next();
    else if (a == "--data")
      s->data = next();
    else if (a == "--batches")
      s->batches = std::stoi(next());
    else if (a == "--overfit")
      s->overfit = std::stoi(next());
    else {
      std::fprintf(stderr, "pose_diagnosis: unknown option '%s'\n", a.c_str());
      return false;
    }
  }
  if (s->model.empty() || s->data.empty()) {
    std::fprintf(stderr,
                 "usage: pose_diagnosis --model CKPT --data ROOT [--batches N] [--overfit N]\n");
    return false;
  }
  return true;
}

double yaw(const torch::Tensor& T) {  // [4, 4]: rotation about y
  return (T[0][2] - T[2][0]).item<double>() / 2.0;
}

TrainBatch batch_of(const KittiDataset& ds, size_t first, size_t n) {
  DataLoader loader(ds, n, 1, 0, false);
  return loader.get(0, first / n);
}

// The training split of the folder at the checkpoint's size, with poses, no augmentation.
DatasetConfig dataset_config(const std::string& data, const ModelCard& card) {
  DatasetConfig dc;
  dc.root = data;
  dc.split_file = data + "/splits/synthetic/train_files.txt";
  dc.width = int(card.width);
  dc.height = int(card.height);
  dc.load_poses = true;
  dc.augment = false;
  return dc;
}

// One batch and what the model makes of it: the depth of frame 0 and PoseNet's transforms
// to frames -1 and +1.
struct Prediction {
  TrainBatch tb;
  torch::Tensor target, depth;
  std::map<int, torch::Tensor> pn;
};

Prediction predict(Trainer& trainer, const TrainerConfig& cfg, const KittiDataset& ds, int b) {
  Prediction p;
  p.tb = batch_of(ds, size_t(b) * 37 * kBatch, kBatch);  // spread over the drives
  p.target = p.tb.images.at(0);
  torch::NoGradGuard no_grad;
  p.depth = disp_to_depth(trainer.depth().forward(p.target).disp.at(0), cfg.card.min_depth,
                          cfg.card.max_depth)
                .second;
  for (int f : {-1, 1}) p.pn[f] = trainer.pose()->transform(p.target, p.tb.images.at(f), f);
  return p;
}

// L_ph of frames -1 and +1 warped to frame 0 with the transforms T(-1) and T(+1).
torch::Tensor warped_loss(const Prediction& p, const std::function<torch::Tensor(int)>& T) {
  const TrainBatch& tb = p.tb;
  const std::vector<torch::Tensor> unwarped{tb.images.at(-1), tb.images.at(1)};
  std::vector<torch::Tensor> w;
  for (int f : {-1, 1}) w.push_back(warp_to_target(tb.images.at(f), p.depth, tb.K, T(f)));
  return photometric_loss(p.target, w, unwarped).loss;
}

// Frame f's transform: the rotation and the translation each the known one or PoseNet's.
torch::Tensor mix(const Prediction& p, int f, bool known_rotation, bool known_translation) {
  torch::Tensor T = (known_rotation ? p.tb.poses.at(f) : p.pn.at(f)).clone();
  T.slice(1, 0, 3).select(2, 3).copy_(
      (known_translation ? p.tb.poses.at(f) : p.pn.at(f)).slice(1, 0, 3).select(2, 3));
  return T;
}

// L_ph with the known poses, PoseNet's, the two mixes and no motion, into l[0..4].
void losses(const Prediction& p, double l[5]) {
  torch::NoGradGuard no_grad;
  l[0] = warped_loss(p, [&](int f) { return p.tb.poses.at(f); }).item<double>();
  l[1] = warped_loss(p, [&](int f) { return p.pn.at(f); }).item<double>();
  l[2] = warped_loss(p, [&](int f) { return mix(p, f, true, false); }).item<double>();
  l[3] = warped_loss(p, [&](int f) { return mix(p, f, false, true); }).item<double>();
  l[4] = warped_loss(p, [&](int) {
           return torch::eye(4).expand({kBatch, 4, 4}).contiguous();
         }).item<double>();
}

// Refinement: T = M(da, dt) T_PoseNet, the 6 parameters per sample and frame free.
// (Axis-angle exactly 0 has no gradient: start a hair off it.) Returns the last L_ph.
double refined_loss(const Prediction& p) {
  torch::manual_seed(0);
  torch::Tensor da = (1e-5 * torch::randn({kBatch, 2, 3})).requires_grad_();
  torch::Tensor dt = torch::zeros({kBatch, 2, 3}, torch::requires_grad());
  torch::optim::Adam opt({da, dt}, torch::optim::AdamOptions(1e-3));
  double refined = 0;
  for (int it = 0; it <= 150; ++it) {
    const torch::Tensor L = warped_loss(p, [&](int f) {
      const int j = f < 0 ? 0 : 1;
      return torch::matmul(transformation_from_parameters(da.select(1, j), dt.select(1, j)),
                           p.pn.at(f));
    });
    refined = L.item<double>();
    opt.zero_grad();
    L.backward();
    opt.step();
  }
  return refined;
}

// Batch b's rows of the frame -1 table: the yaws known, PoseNet's and PoseNet's on the
// mirrored pair, and t_z known and PoseNet's, per sample.
std::string yaw_rows(Trainer& trainer, const Prediction& p, int b) {
  torch::NoGradGuard no_grad;
  auto fl = [](const torch::Tensor& x) { return torch::flip(x, {3}); };
  const torch::Tensor mirrored =
      trainer.pose()->transform(fl(p.target), fl(p.tb.images.at(-1)), -1);
  std::string rows;
  for (int64_t i = 0; i < kBatch; ++i) {
    char line[160];
    std::snprintf(line, sizeof(line), "| %d.%ld | %+.4f | %+.4f | %+.4f | %.3f | %.3f |\n", b,
                  long(i), yaw(p.tb.poses.at(-1)[i]), yaw(p.pn.at(-1)[i]), yaw(mirrored[i]),
                  p.tb.poses.at(-1)[i][2][3].item<double>(), p.pn.at(-1)[i][2][3].item<double>());
    rows += line;
  }
  return rows;
}

// The L_ph table, a row per batch, then the yaw table.
void diagnose(Trainer& trainer, const TrainerConfig& cfg, const KittiDataset& ds, int batches) {
  std::printf(
      "| batch | known | PoseNet | known R + PoseNet t | PoseNet R + known t | no motion | "
      "after refining the pose |\n|---|---|---|---|---|---|---|\n");
  std::string yaws;
  for (int b = 0; b < batches; ++b) {
    const Prediction p = predict(trainer, cfg, ds, b);
    double l[5];
    losses(p, l);
    const double refined = refined_loss(p);
    std::printf("| %d | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n", b, l[0], l[1], l[2], l[3],
                l[4], refined);
    yaws += yaw_rows(trainer, p, b);
  }
  std::printf(
      "\nframe -1: | sample | yaw known | yaw PoseNet | yaw PoseNet, mirrored pair | "
      "t_z known | t_z PoseNet |\n|---|---|---|---|---|---|\n%s",
      yaws.c_str());
}

// --overfit: `steps` Adam steps of PoseNet's regression on one batch of 8 from the
// checkpoint, the rotation entries weighted 1 and 10, printing the mean yaw error.
void overfit_posenet(const TrainerConfig& cfg, const Checkpoint& ckpt, const KittiDataset& ds,
                     int steps) {
  const TrainBatch one = batch_of(ds, 3 * 8, 8);
  std::printf("\noverfitting PoseNet's regression on one batch of 8, %d Adam steps at 1e-4:\n",
              steps);
  for (double w : {1.0, 10.0}) {
    Trainer t(cfg);
    t.load_weights(ckpt);
    PoseNet& pose = t.pose();
    pose->train();
    torch::optim::Adam opt(pose->parameters(), torch::optim::AdamOptions(1e-4));
    double err = 0;
    for (int it = 0; it <= steps; ++it) {
      const torch::Tensor T = pose->transform(one.images.at(0), one.images.at(-1), -1);
      const torch::Tensor d = (T.slice(1, 0, 3) - one.poses.at(-1).slice(1, 0, 3)).abs();
      const torch::Tensor L = (w * d.slice(2, 0, 3).sum() + d.slice(2, 3, 4).sum()) / d.numel();
      err = 0;
      for (int64_t i = 0; i < 8; ++i) err += std::abs(yaw(T[i]) - yaw(one.poses.at(-1)[i])) / 8;
      if (it == 0) std::printf("  rotation weight %g: mean |yaw error| %.4f rad", w, err);
      opt.zero_grad();
      L.backward();
      opt.step();
    }
    std::printf(" -> %.4f rad\n", err);
  }
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  Settings s;
  if (!parse_options(argc, argv, &s)) return 2;
  configure_threads(0);
  const Checkpoint ckpt = Checkpoint::load(s.model);
  TrainerConfig cfg;
  cfg.card = ckpt.card;
  Trainer trainer(cfg);
  trainer.load_weights(ckpt);
  trainer.depth().eval();
  trainer.pose()->eval();
  const KittiDataset ds(dataset_config(s.data, ckpt.card));
  diagnose(trainer, cfg, ds, s.batches);
  if (s.overfit > 0) overfit_posenet(cfg, ckpt, ds, s.overfit);
  return 0;
}
