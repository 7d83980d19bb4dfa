// Training smoke test on a tiny synthetic dataset written in the KITTI raw layout: every
// loss term finite, the total going down, the same seed giving the same losses, and a
// checkpoint that resumes where it stopped.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <set>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/kitti/calibration.h"
#include "rcvc_depth/core/synth/drive_writer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

class TrainerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    configure_threads(0);
    root_ = (fs::temp_directory_path() / ("rcvc_train_" + std::to_string(::getpid()))).string();
    synth::SequenceConfig cfg;
    cfg.width = 128;
    cfg.height = 64;
    cfg.frames = 6;
    const synth::Sequence seq(cfg);
    synth::Renderer r(seq.camera());
    synth::KittiDriveWriter w(root_, "2026_01_01", 1, seq.camera());
    synth::RenderedFrame f;
    for (int i = 0; i < seq.size(); ++i) {
      seq.render(i, &r, &f);
      w.add(i, seq.time(i), seq.camera_pose(i), f);
      poses_.push_back(seq.camera_pose(i));
    }
    kitti::write_splits(root_, "tiny", {w.finish()}, {});
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  static DatasetConfig data() {
    DatasetConfig d;
    d.root = root_;
    d.split_file = root_ + "/splits/tiny/train_files.txt";
    d.width = 96;
    d.height = 64;
    return d;
  }
  static TrainerConfig trainer_config() {
    TrainerConfig t;
    t.card.width = 96;
    t.card.height = 64;
    t.learning_rate = 1e-4;
    t.objective.voxel.nx = 8;
    t.objective.voxel.ny = 6;
    t.objective.voxel.nz = 8;
    return t;
  }
  static std::string root_;
  static std::vector<Eigen::Isometry3d> poses_;  // camera-to-world, as rendered
};
std::string TrainerTest::root_;
std::vector<Eigen::Isometry3d> TrainerTest::poses_;

TEST_F(TrainerTest, DatasetReadsSnippetsIntrinsicsAndAugments) {
  const KittiDataset ds(data());
  ASSERT_EQ(ds.size(), 4u);  // frames 1..4 of 6 have both neighbours
  const Sample s = ds.get(0);
  EXPECT_EQ(s.images.size(), 3u);
  EXPECT_EQ(s.images.at(-1).sizes(), (std::vector<int64_t>{3, 64, 96}));
  // K at 96 x 64 from the normalised 0.58 / 1.92 intrinsics.
  EXPECT_NEAR(s.K[0][0].item<double>(), 0.58 * 96, 1e-4);
  EXPECT_NEAR(s.K[1][1].item<double>(), 1.92 * 64, 1e-4);
  EXPECT_NEAR(s.K[0][2].item<double>(), 48.0, 1e-4);
  // Some epoch/index draws jitter the inputs, never the loss images.
  int jittered = 0;
  for (int e = 0; e < 4; ++e) {
    const Sample a = ds.get(1, e);
    jittered += (a.inputs.at(0) - a.images.at(0)).abs().max().item<double>() > 1e-3;
    EXPECT_LE(a.images.at(0).max().item<double>(), 1.0);
  }
  EXPECT_GT(jittered, 0);
  // Deterministic: the same (epoch, index) twice gives the same tensors.
  EXPECT_EQ((ds.get(2, 3).inputs.at(1) - ds.get(2, 3).inputs.at(1)).abs().max().item<double>(),
            0.0);
  DataLoader loader(ds, 2, 2, 0);
  const TrainBatch b = loader.get(0, 1);
  EXPECT_EQ(b.images.at(0).sizes(), (std::vector<int64_t>{2, 3, 64, 96}));
  // Each epoch's order is a permutation of all samples.
  auto order = loader.epoch_order(3);
  std::sort(order.begin(), order.end());
  EXPECT_EQ(order, (std::vector<size_t>{0, 1, 2, 3}));
}

TEST_F(TrainerTest, LossesStayFiniteAndTheTotalDecreases) {
  const KittiDataset ds(data());
  DataLoader loader(ds, 2, 1, 0, false);
  const TrainBatch batch = loader.get(0, 0);
  Trainer trainer(trainer_config());
  std::vector<double> totals;
  for (int i = 0; i < 12; ++i) {
    const LossTerms L = trainer.step(batch, 0);
    for (const auto& t : {L.total, L.photometric, L.smoothness, L.re, L.df, L.vda}) {
      ASSERT_TRUE(std::isfinite(t.item<double>())) << "step " << i;
    }
    EXPECT_GT(L.vda.item<double>() + L.df.item<double>(), 0.0);
    totals.push_back(L.total.item<double>());
  }
  const double first = (totals[0] + totals[1] + totals[2]) / 3;
  const double last = (totals[9] + totals[10] + totals[11]) / 3;
  std::printf("total loss, mean of steps 1-3: %.4f, of steps 10-12: %.4f\n", first, last);
  EXPECT_LT(last, first);
  EXPECT_EQ(trainer.global_step(), 12);
}

TEST_F(TrainerTest, SameSeedSameLossesAndResumeContinues) {
  const KittiDataset ds(data());
  auto run = [&](int steps, Trainer& t, int from = 0) {
    DataLoader loader(ds, 2, 2, 0);
    std::vector<double> out;
    for (int i = from; i < from + steps; ++i) {
      const int epoch = i / 2;
      out.push_back(t.step(loader.get(epoch, i % 2), epoch).total.item<double>());
    }
    return out;
  };
  Trainer a(trainer_config()), b(trainer_config());
  const auto la = run(4, a), lb = run(4, b);
  EXPECT_EQ(la, lb);  // same seed, same data order and augmentation: same losses

  const std::string dir = root_ + "/ckpt";
  a.save(dir);
  EXPECT_TRUE(fs::exists(dir + "/checkpoint.rcvc"));
  Trainer c(trainer_config());
  ASSERT_TRUE(c.resume(dir));
  EXPECT_EQ(c.global_step(), 4);
  // Resumed weights and optimiser state continue exactly like the original.
  EXPECT_EQ(run(2, a, 4), run(2, c, 4));
  Trainer fresh(trainer_config());
  EXPECT_FALSE(fresh.resume(root_ + "/nothing_here"));
}

namespace {

// Adam's state of every trained parameter, in the optimiser's order.
struct AdamView {
  std::vector<int64_t> steps;
  std::vector<torch::Tensor> moments;  // exp_avg, exp_avg_sq of each parameter (copies)
};

AdamView adam_of(const Trainer& t) {
  AdamView out;
  const auto& states = t.optimizer().state();
  for (const auto& p : t.parameters()) {
    const auto it = states.find(c10::guts::to_string(p.unsafeGetTensorImpl()));
    if (it == states.end()) {
      out.steps.push_back(0);
      continue;
    }
    const auto& a = static_cast<const torch::optim::AdamParamState&>(*it->second);
    out.steps.push_back(a.step());
    out.moments.push_back(a.exp_avg().clone());
    out.moments.push_back(a.exp_avg_sq().clone());
  }
  return out;
}

double max_difference(const std::vector<torch::Tensor>& a, const std::vector<torch::Tensor>& b) {
  if (a.size() != b.size()) return INFINITY;
  double worst = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i].sizes() != b[i].sizes()) return INFINITY;
    worst = std::max(worst, (a[i].to(torch::kFloat64) - b[i].to(torch::kFloat64)).abs().max().item<double>());
  }
  return worst;
}

std::set<std::string> names_in(const fs::path& dir) {
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.insert(e.path().filename().string());
  return out;
}

}  // namespace

// Trainer::save commits checkpoint.rcvc and the optimiser state as one pair: a save that
// fails while writing the optimiser state (no file may grow past 1.5x the checkpoint: the
// state is ~2x) or at the commit itself (checkpoint.rcvc's temporary file cannot be
// created) leaves the previous pair, byte for byte, and nothing else; resuming gives that
// pair's step, weights and Adam moments exactly. A save that succeeds leaves one
// checkpoint.rcvc and the one optimiser file it names. A directory of the layout of before
// (checkpoint.rcvc naming nothing + optimizer.pt) still resumes (a save there removes
// optimizer.pt: it is an optimiser file no checkpoint names); a named state that is
// gone is a CheckpointError naming it.
TEST_F(TrainerTest, CheckpointAndOptimiserStateAreCommittedAsOnePair) {
  const KittiDataset ds(data());
  DataLoader loader(ds, 2, 1, 0);
  Trainer a(trainer_config());
  auto train = [&](int n) {
    for (int i = 0; i < n; ++i) {
      const int64_t s = a.global_step();
      a.step(loader.get(int(s / 2), size_t(s % 2)), int(s / 2));
    }
  };
  const fs::path dir = fs::path(root_) / "pair";
  fs::remove_all(dir);
  train(2);
  a.save(dir.string());
  const TrainerState w2 = a.state();
  const AdamView m2 = adam_of(a);
  const std::string ck2 = rcvc_test::read_bytes(dir / "checkpoint.rcvc");
  const std::set<std::string> files2 = names_in(dir);
  ASSERT_EQ(files2.size(), 2u);
  std::string opt_name;
  for (const auto& f : files2) {
    if (f != "checkpoint.rcvc") opt_name = f;
  }
  const uintmax_t ck_size = ck2.size(), opt_size = fs::file_size(dir / opt_name);
  std::printf("pair at step 2: checkpoint.rcvc %ju bytes, %s %ju bytes\n", ck_size,
              opt_name.c_str(), opt_size);
  ASSERT_GT(opt_size, ck_size * 3 / 2 + 1000);  // Adam's two moments per weight
  train(2);  // step 4: other weights, other moments

  auto expect_pair_at_step_2 = [&](const char* what) {
    EXPECT_EQ(names_in(dir), files2) << what;
    EXPECT_TRUE(rcvc_test::read_bytes(dir / "checkpoint.rcvc") == ck2) << what;
    Trainer r(trainer_config());
    ASSERT_TRUE(r.resume(dir.string())) << what;
    EXPECT_EQ(r.global_step(), 2) << what;
    EXPECT_EQ(max_difference(r.state().tensors, w2.tensors), 0.0) << what;
    const AdamView m = adam_of(r);
    EXPECT_EQ(m.steps, m2.steps) << what;
    EXPECT_EQ(max_difference(m.moments, m2.moments), 0.0) << what;
  };
  // (1) The disk fills while the optimiser state is written.
  {
    std::string err;
    {
      rcvc_test::FileSizeLimit limit(ck_size * 3 / 2);
      ASSERT_TRUE(limit.ok());
      try {
        a.save(dir.string());
      } catch (const std::exception& e) {
        err = e.what();
      }
    }
    EXPECT_FALSE(err.empty()) << "a save past the file size limit did not fail";
    std::printf("save failing in the optimiser state: %s\n", err.c_str());
    expect_pair_at_step_2("failed in the optimiser state");
  }
  // (2) The commit itself fails: checkpoint.rcvc's temporary file cannot be created.
  {
    const fs::path blocker = dir / ("checkpoint.rcvc.tmp." + std::to_string(::getpid()));
    fs::create_directories(blocker);
    EXPECT_THROW(a.save(dir.string()), CheckpointError);
    fs::remove(blocker);
    expect_pair_at_step_2("failed at the commit");
  }
  // (3) A save that succeeds: one checkpoint, the one optimiser file it names.
  a.save(dir.string());
  {
    const std::set<std::string> files4 = names_in(dir);
    EXPECT_EQ(files4.size(), 2u);
    EXPECT_EQ(files4.count(opt_name), 0u);  // the old state is gone
    Trainer r(trainer_config());
    ASSERT_TRUE(r.resume(dir.string()));
    EXPECT_EQ(r.global_step(), 4);
    EXPECT_EQ(max_difference(r.state().tensors, a.state().tensors), 0.0);
    EXPECT_EQ(max_difference(adam_of(r).moments, adam_of(a).moments), 0.0);
    EXPECT_EQ(adam_of(r).steps, std::vector<int64_t>(adam_of(a).steps.size(), 4));
  }
  // (4) The layout of before: checkpoint.rcvc naming no optimiser file, optimizer.pt.
  const fs::path old = fs::path(root_) / "old_layout";
  fs::remove_all(old);
  fs::create_directories(old);
  a.checkpoint().save((old / "checkpoint.rcvc").string());
  {
    torch::serialize::OutputArchive archive;
    a.optimizer().save(archive);
    archive.save_to((old / "optimizer.pt").string());
  }
  {
    Trainer r(trainer_config());
    ASSERT_TRUE(r.resume(old.string()));
    EXPECT_EQ(r.global_step(), 4);
    EXPECT_EQ(max_difference(adam_of(r).moments, adam_of(a).moments), 0.0);
  }
  // (5) The optimiser file the checkpoint names is gone: a named error, no silent reset.
  for (const auto& f : names_in(dir)) {
    if (f != "checkpoint.rcvc") fs::remove(dir / f);
  }
  Trainer r(trainer_config());
  try {
    r.resume(dir.string());
    ADD_FAILURE() << "resume without the named optimiser state did not fail";
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("optimizer_step4_"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
  fs::remove_all(old);
}

// Known poses: the dataset's relative pose of each source frame equals the rendered
// cameras' inv(T_w_src) T_w_tgt (computed here with Eigen from the renderer's poses, not
// from poses.txt) to 1e-6, and a flipped sample's pose is the mirrored motion.
TEST_F(TrainerTest, KnownPosesAreTheRenderedRelativePoses) {
  DatasetConfig d = data();
  d.load_poses = true;
  d.augment = false;
  const KittiDataset ds(d);
  double worst = 0, travelled = 0;
  for (size_t i = 0; i < ds.size(); ++i) {
    const Sample s = ds.get(i);
    ASSERT_EQ(s.poses.size(), 2u);
    for (int f : {-1, 1}) {
      const int t = s.entry.frame;
      const Eigen::Matrix4d ref = (poses_[size_t(t + f)].inverse() * poses_[size_t(t)]).matrix();
      const torch::Tensor T = s.poses.at(f).to(torch::kFloat64);
      for (int r = 0; r < 4; ++r) {
        for (int c = 0; c < 4; ++c)
          worst = std::max(worst, std::abs(T[r][c].item<double>() - ref(r, c)));
      }
      travelled += ref.block<3, 1>(0, 3).norm();
    }
  }
  std::printf("known poses vs rendered: max abs difference %.3g, mean |t| %.3f m\n", worst,
              travelled / (2.0 * ds.size()));
  EXPECT_LT(worst, 1e-6);
  EXPECT_GT(travelled / (2.0 * ds.size()), 0.3);  // the car moves 0.5-1.5 m per frame

  // Flip: mirroring x in both frames mirrors the motion, S T S.
  const torch::Tensor A = torch::eye(4, torch::kFloat64), B = torch::eye(4, torch::kFloat64);
  B[0][3] = 0.7;  // source 0.7 m to the right of the target (camera-to-world)
  B[2][3] = 1.2;
  const torch::Tensor plain = relative_pose(A, B, false), mirrored = relative_pose(A, B, true);
  EXPECT_NEAR(plain[0][3].item<double>(), -0.7, 1e-6);
  EXPECT_NEAR(mirrored[0][3].item<double>(), 0.7, 1e-6);
  EXPECT_NEAR(mirrored[2][3].item<double>(), -1.2, 1e-6);
  EXPECT_THROW(kitti::read_poses(root_ + "/no_such_drive/poses.txt"), std::runtime_error);
}

// Known-pose training: the depth is in metres (the drives' poses set the scale), the
// disparity sigmoid stays off its floor, and PoseNet, trained beside by regression, moves
// its translation towards the true one. A tiny configuration, 40 steps.
struct FloorRun {
  double floor_share = 1, first_pose = 0, last_pose = 0, median_depth = 0;
};

FloorRun train_for_floor(const KittiDataset& ds, TrainerConfig cfg, bool known) {
  DataLoader loader(ds, 2, 1, 0);
  Trainer trainer(cfg);
  FloorRun r;
  for (int i = 0; i < 40; ++i) {
    const TrainBatch b = loader.get(i / 2, size_t(i % 2));
    const LossTerms L = trainer.step(b, i / 2, {}, known ? &b.poses : nullptr);
    const torch::Tensor depth =
        disp_to_depth(L.disp, cfg.card.min_depth, cfg.card.max_depth).second;
    r.floor_share = (depth < cfg.card.min_depth * 1.01).to(torch::kFloat64).mean().item<double>();
    r.median_depth = depth.median().item<double>();
    if (i < 4) r.first_pose += L.pose.item<double>() / 4;
    if (i >= 36) r.last_pose += L.pose.item<double>() / 4;
  }
  return r;
}

TEST_F(TrainerTest, KnownPoseTrainingStaysOffTheDepthFloor) {
  DatasetConfig d = data();
  d.load_poses = true;
  const KittiDataset ds(d);
  TrainerConfig cfg = trainer_config();
  cfg.learning_rate = 2e-4;
  TrainerConfig mono = cfg;  // Monodepth2's start: PoseNet, disparity sigmoid at 0.5
  const FloorRun m = train_for_floor(ds, mono, false);
  std::printf("PoseNet, Monodepth2 init, 40 steps: floor share %.4f, median depth %.3f\n",
              m.floor_share, m.median_depth);
  cfg.init_depth = 10;
  cfg.objective.pose_supervision = 1;
  const FloorRun k = train_for_floor(ds, cfg, true);
  std::printf(
      "known poses, init 10 m, 40 steps: floor share %.4f, median depth %.3f m, L_pose "
      "%.4f -> %.4f\n",
      k.floor_share, k.median_depth, k.first_pose, k.last_pose);
  EXPECT_LT(k.floor_share, 0.02);
  // Metres (the synthetic street's median depth is 8-15 m) where the free gauge of
  // PoseNet training sits at ~0.2 units, twice the 0.1 floor: the cause of the collapse.
  EXPECT_GT(k.median_depth, 2.0);
  EXPECT_LT(m.median_depth, 0.5);
  EXPECT_LT(k.last_pose, k.first_pose);  // PoseNet learns the known poses beside
}

// --train-parts pose (the PoseNet stage of the recipe): DepthNet and OffsetNet stay exactly
// as they were, weights and batch-norm running statistics alike, while PoseNet learns.
TEST_F(TrainerTest, FrozenPartsKeepWeightsAndBatchNormStatistics) {
  DatasetConfig d = data();
  d.load_poses = true;
  const KittiDataset ds(d);
  DataLoader loader(ds, 2, 1, 0);
  TrainerConfig cfg = trainer_config();
  cfg.train_parts = {"pose"};
  cfg.objective.use_dfa = false;
  cfg.objective.use_vda = false;
  cfg.objective.pose_supervision = 1;
  cfg.objective.pose_rotation_weight = 10;
  Trainer trainer(cfg);
  auto snapshot = [](torch::nn::Module& m) {
    std::vector<torch::Tensor> t;
    for (const auto& p : m.parameters()) t.push_back(p.detach().clone());
    for (const auto& b : m.buffers()) t.push_back(b.detach().clone());
    return t;
  };
  auto max_change = [&](torch::nn::Module& m, const std::vector<torch::Tensor>& before) {
    const std::vector<torch::Tensor> now = snapshot(m);
    double worst = 0;
    for (size_t i = 0; i < now.size(); ++i) {
      if (now[i].is_floating_point())
        worst = std::max(worst, (now[i] - before[i]).abs().max().item<double>());
    }
    return worst;
  };
  const auto enc = snapshot(*trainer.depth().encoder()), dec = snapshot(*trainer.depth().decoder());
  const auto off = snapshot(*trainer.offset()), pose = snapshot(*trainer.pose());
  for (int i = 0; i < 3; ++i) {
    const TrainBatch b = loader.get(0, size_t(i % 2));
    trainer.step(b, 0, {}, &b.poses);
  }
  std::printf(
      "after 3 PoseNet-only steps: max change encoder %.3g, decoder %.3g, offset %.3g, "
      "pose %.3g\n",
      max_change(*trainer.depth().encoder(), enc), max_change(*trainer.depth().decoder(), dec),
      max_change(*trainer.offset(), off), max_change(*trainer.pose(), pose));
  EXPECT_EQ(max_change(*trainer.depth().encoder(), enc), 0.0);  // BN running stats included
  EXPECT_EQ(max_change(*trainer.depth().decoder(), dec), 0.0);
  EXPECT_EQ(max_change(*trainer.offset(), off), 0.0);
  EXPECT_GT(max_change(*trainer.pose(), pose), 1e-6);
}

// Real drives beside synthetic ones: the two shared KITTI odometry clips read in their own
// layout (image_0, calib.txt's P0, poses.txt), each with its own intrinsics, mixed with
// the synthetic drive by weight; kitti_object is refused (evaluation only).
TEST_F(TrainerTest, MixesRealOdometryClipsWithSyntheticDrivesByWeight) {
  const std::string real = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real";
  RCVC_REQUIRE_DATA(real + "/kitti_odometry_clip1/poses.txt");
  RCVC_REQUIRE_DATA(real + "/kitti_odometry_clip2/poses.txt");
  RCVC_REQUIRE_DATA(real + "/kitti_object/velodyne");
  DatasetConfig d = data();
  d.sources = parse_data_sources(root_ + "=0.5, " + real + "/kitti_odometry_clip1=0.25," + real +
                                     "/kitti_odometry_clip2 = 0.25",
                                 "splits/tiny/train_files.txt");
  ASSERT_EQ(d.sources.size(), 3u);
  EXPECT_EQ(d.sources[0].split_file, root_ + "/splits/tiny/train_files.txt");
  EXPECT_DOUBLE_EQ(d.sources[2].weight, 0.25);
  d.augment = false;
  d.load_poses = true;
  const KittiDataset ds(d);
  EXPECT_EQ(ds.layout(0), kitti::DataLayout::kRaw);
  EXPECT_EQ(ds.layout(1), kitti::DataLayout::kOdometry);
  // 49 snippets a clip (frames 1..49 of 51) fill a quarter each: an epoch of 196, the
  // 4 synthetic snippets repeated to its half.
  EXPECT_EQ(ds.source_counts(), (std::vector<size_t>{98, 49, 49}));
  ASSERT_EQ(ds.size(), 196u);
  const Sample synth = ds.get(0);
  const Sample c1 = ds.get(98), c2 = ds.get(98 + 49);
  EXPECT_EQ(c1.entry.frame, 1);
  EXPECT_EQ(c1.images.at(0).sizes(), (std::vector<int64_t>{3, 64, 96}));
  // Each clip's own calibration at 96 x 64: clip1 1226 x 370, fx 707.0912, cy 183.1104;
  // clip2 1241 x 376, fx 718.856.
  EXPECT_NEAR(c1.K[0][0].item<double>(), 707.0912 / 1226 * 96, 1e-3);
  EXPECT_NEAR(c1.K[1][2].item<double>(), 183.1104 / 370 * 64, 1e-3);
  EXPECT_NEAR(c2.K[0][0].item<double>(), 718.856 / 1241 * 96, 1e-3);
  EXPECT_NEAR(synth.K[0][0].item<double>(), 0.58 * 96, 1e-4);
  // Frame 1's source -1 is frame 0 (the identity): T = T_w_1, 1.199 m forward.
  EXPECT_NEAR(c1.poses.at(-1)[2][3].item<double>(), 1.198998, 1e-5);
  EXPECT_NEAR(c1.poses.at(1)[2][3].item<double>(), -1.19, 0.1);  // the next frame, ahead
  // Gray frames replicated to three channels.
  EXPECT_EQ((c1.images.at(0)[0] - c1.images.at(0)[1]).abs().max().item<double>(), 0.0);
  EXPECT_GT(c1.images.at(0).std().item<double>(), 0.05);
  DatasetConfig bad = d;
  bad.sources = parse_data_sources(real + "/kitti_object", "");
  EXPECT_THROW(KittiDataset{bad}, std::invalid_argument);
  bad.sources = parse_data_sources(root_ + "=0.5," + real + "/kitti_odometry_clip1", "splits/tiny/train_files.txt");
  EXPECT_THROW(KittiDataset{bad}, std::invalid_argument);  // a weight for one, none for the other
  EXPECT_THROW(parse_data_sources(root_ + "=-1", ""), std::invalid_argument);
  EXPECT_THROW(parse_data_sources(root_ + "=x", ""), std::invalid_argument);
  EXPECT_THROW(parse_data_sources(" , ", ""), std::invalid_argument);
}

// Gray inputs: with gray_probability 1 every augmented input has R = G = B (the loss images
// keep their colour); with 0 the inputs are as before.
TEST_F(TrainerTest, GrayAugmentationTurnsTheInputsGrayAndKeepsTheLossImages) {
  DatasetConfig d = data();
  d.gray_probability = 1;
  const KittiDataset gray(d);
  d.gray_probability = 0;
  const KittiDataset colour(d);
  for (size_t i = 0; i < gray.size(); ++i) {
    const Sample g = gray.get(i, 1), c = colour.get(i, 1);
    EXPECT_EQ((g.inputs.at(0)[0] - g.inputs.at(0)[2]).abs().max().item<double>(), 0.0);
    EXPECT_GT((g.images.at(0)[0] - g.images.at(0)[2]).abs().max().item<double>(), 0.05);
    EXPECT_EQ((g.images.at(0) - c.images.at(0)).abs().max().item<double>(), 0.0);
    EXPECT_GT((c.inputs.at(0)[0] - c.inputs.at(0)[2]).abs().max().item<double>(), 0.05);
  }
}
