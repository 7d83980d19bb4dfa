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

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/geometry/pose.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"

using namespace rcvc_depth::core;

namespace {

double yaw(const torch::Tensor& T) {  // [4, 4]: rotation about y
  return (T[0][2] - T[2][0]).item<double>() / 2.0;
}

TrainBatch batch_of(const KittiDataset& ds, size_t first, size_t n) {
  DataLoader loader(ds, n, 1, 0, false);
  return loader.get(0, first / n);
}

}  // namespace

int main(int argc, char** argv) {
  prepare_process(argv);
  std::string model, data;
  int batches = 4, overfit = 0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "pose_diagnosis: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--model")
      model = next();
    else if (a == "--data")
      data = next();
    else if (a == "--batches")
      batches = std::stoi(next());
    else if (a == "--overfit")
      overfit = std::stoi(next());
    else {
      std::fprintf(stderr, "pose_diagnosis: unknown option '%s'\n", a.c_str());
      return 2;
    }
  }
  if (model.empty() || data.empty()) {
    std::fprintf(stderr,
                 "usage: pose_diagnosis --model CKPT --data ROOT [--batches N] [--overfit N]\n");
    return 2;
  }
  configure_threads(0);
  const Checkpoint ckpt = Checkpoint::load(model);
  TrainerConfig cfg;
  cfg.card = ckpt.card;
  Trainer trainer(cfg);
  trainer.load_weights(ckpt);
  trainer.depth().eval();
  trainer.pose()->eval();
  DatasetConfig dc;
  dc.root = data;
  dc.split_file = data + "/splits/synthetic/train_files.txt";
  dc.width = int(ckpt.card.width);
  dc.height = int(ckpt.card.height);
  dc.load_poses = true;
  dc.augment = false;
  const KittiDataset ds(dc);
  const int64_t B = 4;
  std::printf(
      "| batch | known | PoseNet | known R + PoseNet t | PoseNet R + known t | no motion | "
      "after refining the pose |\n|---|---|---|---|---|---|---|\n");
  std::string yaws;
  for (int b = 0; b < batches; ++b) {
    const TrainBatch tb = batch_of(ds, size_t(b) * 37 * B, B);  // spread over the drives
    const torch::Tensor target = tb.images.at(0);
    torch::Tensor depth;
    std::map<int, torch::Tensor> pn;
    {
      torch::NoGradGuard no_grad;
      depth = disp_to_depth(trainer.depth().forward(target).disp.at(0), cfg.card.min_depth,
                            cfg.card.max_depth)
                  .second;
      for (int f : {-1, 1}) pn[f] = trainer.pose()->transform(target, tb.images.at(f), f);
    }
    const std::vector<torch::Tensor> unwarped{tb.images.at(-1), tb.images.at(1)};
    auto ph = [&](const std::function<torch::Tensor(int)>& T) {
      std::vector<torch::Tensor> w;
      for (int f : {-1, 1}) w.push_back(warp_to_target(tb.images.at(f), depth, tb.K, T(f)));
      return photometric_loss(target, w, unwarped).loss;
    };
    auto mix = [&](int f, bool known_rotation, bool known_translation) {
      torch::Tensor T = (known_rotation ? tb.poses.at(f) : pn.at(f)).clone();
      T.slice(1, 0, 3).select(2, 3).copy_(
          (known_translation ? tb.poses.at(f) : pn.at(f)).slice(1, 0, 3).select(2, 3));
      return T;
    };
    double l[5];
    {
      torch::NoGradGuard no_grad;
      l[0] = ph([&](int f) { return tb.poses.at(f); }).item<double>();
      l[1] = ph([&](int f) { return pn.at(f); }).item<double>();
      l[2] = ph([&](int f) { return mix(f, true, false); }).item<double>();
      l[3] = ph([&](int f) { return mix(f, false, true); }).item<double>();
      l[4] = ph([&](int) { return torch::eye(4).expand({B, 4, 4}).contiguous(); }).item<double>();
    }
    // Refinement: T = M(da, dt) T_PoseNet, the 6 parameters per sample and frame free.
    // (Axis-angle exactly 0 has no gradient: start a hair off it.)
    torch::manual_seed(0);
    torch::Tensor da = (1e-5 * torch::randn({B, 2, 3})).requires_grad_();
    torch::Tensor dt = torch::zeros({B, 2, 3}, torch::requires_grad());
    torch::optim::Adam opt({da, dt}, torch::optim::AdamOptions(1e-3));
    double refined = 0;
    for (int it = 0; it <= 150; ++it) {
      const torch::Tensor L = ph([&](int f) {
        const int j = f < 0 ? 0 : 1;
        return torch::matmul(transformation_from_parameters(da.select(1, j), dt.select(1, j)),
                             pn.at(f));
      });
      refined = L.item<double>();
      opt.zero_grad();
      L.backward();
      opt.step();
    }
    std::printf("| %d | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n", b, l[0], l[1], l[2], l[3],
                l[4], refined);
    torch::NoGradGuard no_grad;
    auto fl = [](const torch::Tensor& x) { return torch::flip(x, {3}); };
    const torch::Tensor mirrored = trainer.pose()->transform(fl(target), fl(tb.images.at(-1)), -1);
    for (int64_t i = 0; i < B; ++i) {
      char line[160];
      std::snprintf(line, sizeof(line), "| %d.%ld | %+.4f | %+.4f | %+.4f | %.3f | %.3f |\n", b,
                    long(i), yaw(tb.poses.at(-1)[i]), yaw(pn.at(-1)[i]), yaw(mirrored[i]),
                    tb.poses.at(-1)[i][2][3].item<double>(), pn.at(-1)[i][2][3].item<double>());
      yaws += line;
    }
  }
  std::printf(
      "\nframe -1: | sample | yaw known | yaw PoseNet | yaw PoseNet, mirrored pair | "
      "t_z known | t_z PoseNet |\n|---|---|---|---|---|---|\n%s",
      yaws.c_str());
  if (overfit <= 0) return 0;

  const TrainBatch one = batch_of(ds, 3 * 8, 8);
  std::printf("\noverfitting PoseNet's regression on one batch of 8, %d Adam steps at 1e-4:\n",
              overfit);
  for (double w : {1.0, 10.0}) {
    Trainer t(cfg);
    t.load_weights(ckpt);
    PoseNet& pose = t.pose();
    pose->train();
    torch::optim::Adam opt(pose->parameters(), torch::optim::AdamOptions(1e-4));
    double err = 0;
    for (int it = 0; it <= overfit; ++it) {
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
  return 0;
}
