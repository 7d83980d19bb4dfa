// Online adaptation (core, no ROS): the guard's rollback, the registry hand-off,
// checkpoints that survive kill -9 mid-write, and VDA with true vs wrong poses on real
// KITTI frames.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "rcvc_depth/core/adaptation.h"
#include "rcvc_depth/core/model_registry.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

namespace {

const std::string kModel = std::string(RCVC_SOURCE_DIR) + "/models/default.rcvc";

// Frames of a synthetic drive at the shipped model's size, with their true poses.
std::vector<AdaptFrame> synthetic_frames(OnlineAdapter& a, int n, uint64_t seed = 3) {
  synth::SequenceConfig cfg;
  cfg.seed = seed;
  cfg.width = a.card().width;
  cfg.height = a.card().height;
  cfg.frames = n;
  const synth::Sequence seq(cfg);
  synth::Renderer r(seq.camera());
  synth::RenderedFrame f;
  std::vector<AdaptFrame> out;
  const auto& c = seq.camera();
  for (int i = 0; i < n; ++i) {
    seq.render(i, &r, &f);
    out.push_back(a.prepare(f.rgb, ColorOrder::kRGB, c.fx, c.fy, c.cx, c.cy, seq.time(i),
                            seq.camera_pose(i)));
  }
  return out;
}

double weights_sum(Trainer& t) {
  double s = 0;
  for (const auto& p : t.parameters()) s += p.abs().sum().item<double>();
  return s;
}

AdaptationConfig fine_tune_config(const std::string& key, double lr) {
  AdaptationConfig c;
  c.model_path = kModel;
  c.fine_tune = true;
  c.learning_rate = lr;
  c.holdout_every = 2;
  c.snapshot_every = 1;
  c.registry_key = key;
  return c;
}

}  // namespace

TEST(Adaptation, GuardRollsBackADivergingUpdate) {
  configure_threads(0);
  OnlineAdapter a(fine_tune_config("test_guard", 1.0));  // lr 1: Adam moves every weight by ~1
  const auto frames = synthetic_frames(a, 6);
  const double w0 = weights_sum(a.trainer());
  const int64_t step0 = a.step();  // the model card's training step: adaptation continues it

  const WindowResult h = a.process(frames[0], frames[1], frames[2]);
  EXPECT_TRUE(h.held_out);
  EXPECT_FALSE(h.updated);
  const double held_out_value = h.terms.total.item<double>();
  ASSERT_TRUE(std::isfinite(held_out_value));
  EXPECT_EQ(h.pose_source, "given");

  const WindowResult u = a.process(frames[1], frames[2], frames[3]);
  EXPECT_TRUE(u.rolled_back) << u.note;
  EXPECT_FALSE(u.updated);
  EXPECT_FALSE(u.snapshot);
  EXPECT_NEAR(u.guard_before, held_out_value, 1e-6);
  // The diverged weights were worse by more than the threshold (or not finite at all).
  EXPECT_FALSE(u.guard_after <= u.guard_before * 1.05) << u.guard_after;
  EXPECT_EQ(a.rollbacks(), 1);
  EXPECT_EQ(a.step(), step0);  // no step taken

  // The restored weights give the pre-update consistency again, exactly the weights of
  // before, and nothing reached the registry: a depth nodelet never saw the diverged net.
  const LossTerms again = a.evaluate(frames[0], frames[1], frames[2]);
  EXPECT_NEAR(again.total.item<double>(), held_out_value, 1e-5 * held_out_value);
  EXPECT_DOUBLE_EQ(weights_sum(a.trainer()), w0);
  EXPECT_EQ(ModelRegistry::instance().version("test_guard"), 0u);
  EXPECT_EQ(u.weights_version, 0u);
}

TEST(Adaptation, AcceptedStepsAreHandedOffAsAnInferenceCopy) {
  configure_threads(0);
  OnlineAdapter a(fine_tune_config("test_handoff", 1e-6));
  const auto frames = synthetic_frames(a, 5);
  const double w0 = weights_sum(a.trainer());
  const int64_t step0 = a.step();
  a.process(frames[0], frames[1], frames[2]);  // held out
  const WindowResult u = a.process(frames[1], frames[2], frames[3]);
  ASSERT_TRUE(u.updated) << u.note;
  EXPECT_FALSE(u.rolled_back);
  EXPECT_TRUE(u.snapshot);
  EXPECT_EQ(a.step(), step0 + 1);
  EXPECT_NE(weights_sum(a.trainer()), w0);
  EXPECT_LE(u.guard_after, u.guard_before * 1.05);

  const PublishedModel p = ModelRegistry::instance().get("test_handoff");
  ASSERT_TRUE(p.model);
  EXPECT_EQ(p.version, 1u);
  EXPECT_EQ(u.weights_version, 1u);
  // The hand-off copy (folded batch norm) predicts what the adapter's network predicts.
  torch::Tensor ours;
  {
    torch::NoGradGuard g;
    a.trainer().depth().eval();
    ours = a.trainer().depth().forward(frames[2].image).disp[0];
  }
  const torch::Tensor theirs = p.model->infer(frames[2].image).disp;
  EXPECT_LT((ours - theirs).abs().max().item<double>(), 1e-4);
}

TEST(Adaptation, RegistryReadersOnlySeeWholeModels) {
  configure_threads(1);
  ModelCard card;
  card.width = 128;
  card.height = 64;
  const torch::Tensor x = torch::rand({1, 3, 64, 128});
  std::vector<std::shared_ptr<DepthModel>> models;
  std::vector<double> expected;
  for (int i = 0; i < 4; ++i) {
    torch::manual_seed(100 + i);
    auto m = std::make_shared<DepthModel>(card);
    m->eval();
    m->fold_batch_norm();
    expected.push_back(m->infer(x).disp.sum().item<double>());
    models.push_back(m);
  }
  ModelRegistry& reg = ModelRegistry::instance();
  reg.publish("test_swap", models[0], "first");
  std::atomic<bool> stop{false};
  std::atomic<long> reads{0}, bad{0};
  std::thread reader([&] {
    c10::InferenceMode guard;
    while (!stop) {
      const PublishedModel p = reg.get("test_swap");
      const double v = p.model->infer(x).disp.sum().item<double>();
      if (std::abs(v - expected.at(p.version - 1)) > 1e-9 * std::abs(v)) ++bad;
      ++reads;
    }
  });
  // Publish while the reader is mid-inference: a few reads between two swaps.
  auto let_read = [&](long n) {
    const long until = reads + n;
    const auto t0 = std::chrono::steady_clock::now();
    while (reads < until && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(30))
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
  };
  for (int i = 1; i < 4; ++i) {
    let_read(3);
    EXPECT_EQ(reg.publish("test_swap", models[i], "next"), uint64_t(i + 1));
  }
  let_read(3);
  stop = true;
  reader.join();
  EXPECT_GE(reads.load(), 12);
  EXPECT_EQ(bad.load(), 0);
  EXPECT_EQ(reg.version("test_swap"), 4u);
}

TEST(Adaptation, CheckpointKilledMidWriteLeavesThePreviousLoadable) {
  const fs::path dir = fs::temp_directory_path() / ("rcvc_adapt_ckpt_" + std::to_string(getpid()));
  fs::remove_all(dir);
  AdaptationConfig c;
  c.model_path = kModel;
  c.checkpoint_dir = dir.string();
  OnlineAdapter a(c);
  const std::string first = a.save_checkpoint();
  ASSERT_TRUE(fs::exists(first));
  for (int delay_ms : {0, 30, 150}) {
    // The child writes checkpoints in a loop (a save runs no parallel torch op, so a
    // forked child of this multi-threaded process may run it).
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      for (;;) a.save_checkpoint();
    }
    // Wait until the child is inside a write (its temporary file exists), then kill it.
    bool mid_write = false;
    const auto t0 = std::chrono::steady_clock::now();
    while (!mid_write && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60)) {
      for (const auto& e : fs::directory_iterator(dir)) {
        if (e.path().filename().string().find(".tmp.") != std::string::npos) mid_write = true;
      }
      if (!mid_write) std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms));
    bool still_writing = false;
    for (const auto& e : fs::directory_iterator(dir)) {
      if (e.path().filename().string().find(".tmp.") != std::string::npos) still_writing = true;
    }
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
    EXPECT_TRUE(mid_write) << "the child never started a write";
    EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL);
    if (delay_ms == 0) {
      EXPECT_TRUE(still_writing);
    }
    // Every finished checkpoint loads, the newest one is found, the partial one is not
    // taken for a checkpoint.
    int finished = 0;
    for (const auto& e : fs::directory_iterator(dir)) {
      const std::string name = e.path().filename().string();
      if (name.find(".tmp.") != std::string::npos) continue;
      ++finished;
      EXPECT_NO_THROW(Checkpoint::load(e.path().string())) << name;
    }
    EXPECT_GE(finished, 1);
    std::vector<std::string> skipped;
    const std::string latest = OnlineAdapter::latest_checkpoint(dir.string(), &skipped);
    EXPECT_FALSE(latest.empty());
    EXPECT_TRUE(skipped.empty());
    EXPECT_NO_THROW(Checkpoint::load(first));
  }
  // A restart resumes from the newest checkpoint.
  c.resume = true;
  OnlineAdapter resumed(c);
  EXPECT_EQ(resumed.resumed_from(), OnlineAdapter::latest_checkpoint(dir.string()));
  fs::remove_all(dir);
}

// Resume takes the newest checkpoint that loads, names the newer damaged ones it passed
// over, and starts from the weights that were saved (not the ~model file's).
TEST(Adaptation, ResumeSkipsADamagedNewerCheckpointNamesItAndLoadsTheSavedWeights) {
  const fs::path dir = fs::temp_directory_path() / ("rcvc_adapt_resume_" + std::to_string(getpid()));
  fs::remove_all(dir);
  AdaptationConfig c;
  c.model_path = kModel;
  c.checkpoint_dir = dir.string();
  OnlineAdapter a(c);
  {
    torch::NoGradGuard no_grad;  // weights no model file has
    for (auto& p : a.trainer().depth().decoder()->parameters()) p.mul_(1.05);
  }
  const std::string saved = a.save_checkpoint();
  const std::string damaged = (dir / "adapt_step99999999_20261215T000000Z.rcvc").string();
  {
    std::ofstream f(damaged, std::ios::binary);
    f << "not a checkpoint";
  }
  c.resume = true;
  OnlineAdapter resumed(c);
  EXPECT_EQ(resumed.resumed_from(), saved);
  ASSERT_EQ(resumed.resume_skipped().size(), 1u);
  EXPECT_EQ(resumed.resume_skipped()[0].rfind(damaged + ": ", 0), 0u) << resumed.resume_skipped()[0];
  // The same weights as the adapter that saved them, unlike the model file's.
  const torch::Tensor image = torch::rand({1, 3, 96, 320}, torch::TensorOptions().dtype(torch::kFloat32));
  torch::Tensor d_saved, d_resumed, d_file;
  {
    c10::InferenceMode guard;
    d_saved = a.snapshot()->infer(image).depth;
    d_resumed = resumed.snapshot()->infer(image).depth;
    d_file = DepthModel::load(kModel).infer(image).depth;
  }
  const double same = (d_saved - d_resumed).abs().max().item<double>();
  const double moved = (d_saved - d_file).abs().max().item<double>();
  std::printf("resumed vs saved weights: max |depth diff| %.2e; vs the model file %.2e\n", same, moved);
  EXPECT_LE(same, 1e-3);  // the checkpoint is fp32; the snapshot folds batch norm
  EXPECT_GT(moved, 100 * std::max(same, 1e-6));
  fs::remove_all(dir);
}

// Six consecutive real KITTI frames with their ground-truth poses: consistency is finite,
// and the VDA term between frames is lower with the true poses than with a wrong one.
TEST(Adaptation, RealKittiVdaPrefersTruePoses) {
  configure_threads(0);
  const std::string root = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_odometry_00";
  std::ifstream poses_in(root + "/poses.txt");
  ASSERT_TRUE(poses_in.good()) << root;
  AdaptationConfig c;
  c.model_path = kModel;
  OnlineAdapter a(c);
  std::vector<AdaptFrame> frames;
  for (int i = 0; i < 6; ++i) {
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 4; ++k) poses_in >> m(r, k);
    char name[32];
    std::snprintf(name, sizeof(name), "/image_0/%06d.png", i);
    const cv::Mat gray = cv::imread(root + name, cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(gray.empty()) << name;
    frames.push_back(a.prepare(gray, ColorOrder::kRGB, 718.856, 718.856, 607.1928, 185.2157,
                               0.1 * i, Eigen::Isometry3d(m)));
  }
  for (int t = 1; t + 1 < 6; ++t) {
    const LossTerms truth = a.evaluate(frames[t - 1], frames[t], frames[t + 1]);
    for (const auto& v :
         {truth.photometric, truth.smoothness, truth.re, truth.df, truth.vda, truth.total})
      EXPECT_TRUE(std::isfinite(v.item<double>()));
    EXPECT_TRUE(std::isfinite(a.pose_scale()));
    // Wrong: the neighbours' poses swapped (the car seen driving backwards).
    AdaptFrame prev = frames[t - 1], next = frames[t + 1];
    std::swap(prev.camera_pose, next.camera_pose);
    const LossTerms wrong = a.evaluate(prev, frames[t], next);
    EXPECT_LT(truth.vda.item<double>(), wrong.vda.item<double>()) << "window " << t;
    EXPECT_LT(truth.photometric.item<double>(), wrong.photometric.item<double>()) << "window " << t;
    std::printf(
        "window %d: pose scale %.5f; L_VDA true %.5f, wrong %.5f; L_ph true %.4f, wrong %.4f\n", t,
        a.pose_scale(), truth.vda.item<double>(), wrong.vda.item<double>(),
        truth.photometric.item<double>(), wrong.photometric.item<double>());
  }
}
