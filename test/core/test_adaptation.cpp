// Online adaptation (core, no ROS): the guard's rollback, the registry hand-off,
// checkpoints that survive kill -9 mid-write, and VDA with true vs wrong poses on real
// KITTI frames.
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <thread>

#include "rcvc_depth/core/adapt/adaptation.h"
#include "rcvc_depth/core/adapt/model_registry.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"
#include "support/loss_terms_support.h"
#include "support/test_support.h"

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

// The memo recognises inputs by value: a copy is kept (writing into the caller's tensor
// afterwards changes nothing), one changed element is another input, and only the newest
// `capacity` inputs stay.
TEST(ForwardMemo, RecognisesInputsByValueKeepsACopyAndTheNewestOnes) {
  InputMemo<int> memo(2);
  torch::Tensor a = torch::rand({1, 3, 8, 8}), b = torch::rand({1, 3, 8, 8});
  memo.add(a, 1);
  const torch::Tensor a_values = a.clone();
  a.mul_(2);  // the caller reuses its buffer
  ASSERT_NE(memo.find(a_values), nullptr);
  EXPECT_EQ(*memo.find(a_values.clone()), 1);  // another tensor, the same values
  EXPECT_EQ(memo.find(a), nullptr);
  torch::Tensor one_off = a_values.clone();
  one_off[0][1][4][4] += 1e-6;
  EXPECT_EQ(memo.find(one_off), nullptr);
  EXPECT_EQ(memo.find(a_values.view({1, 3, 64})), nullptr);  // the same values, other sizes
  EXPECT_EQ(memo.find(a_values.to(torch::kDouble)), nullptr);
  memo.add(b, 2);
  memo.add(one_off, 3);  // capacity 2: a_values's entry goes
  EXPECT_EQ(memo.find(a_values), nullptr);
  EXPECT_EQ(*memo.find(b), 2);
  EXPECT_EQ(*memo.find(one_off), 3);
  EXPECT_EQ(memo.size(), 2u);
  EXPECT_EQ(memo.hits(), 4);
  EXPECT_EQ(memo.misses(), 5);
}

// Successive windows of a stream share two frames: the next window takes the outputs on
// them from the memo (one DepthNet forward, one PoseNet pair and one OffsetNet
// extraction instead of three, two and three) and its terms are those of a window that
// computes everything. After an optimiser step the memo holds nothing of the old weights.
TEST(Adaptation, AStreamsNextWindowReusesTheSharedFramesOutputsAndKeepsTheTerms) {
  configure_threads(0);
  const rcvc_test::OneConvKernel one_kernel;  // the memo compared, not the kernels
  AdaptationConfig c;
  c.model_path = kModel;
  c.use_given_poses = false;  // PoseNet's poses: its pairs are reused too
  OnlineAdapter reusing(c);
  c.reuse_forwards = false;
  OnlineAdapter computing(c);
  const auto frames = synthetic_frames(reusing, 7);
  ForwardMemo& memo = reusing.forward_memo();
  double worst = 0;
  for (int k = 0; k + 2 < 6; ++k) {
    const long d0 = memo.depth.hits(), p0 = memo.pose.hits(), f0 = memo.phi.hits();
    const LossTerms L = reusing.evaluate(frames[k], frames[k + 1], frames[k + 2]);
    const LossTerms R = computing.evaluate(frames[k], frames[k + 1], frames[k + 2]);
    worst = std::max({worst, rcvc_test::worst_term_difference(L, R),
                      (L.disp - R.disp).abs().max().item<double>()});
    const long expect_frames = k == 0 ? 0 : 2, expect_pairs = k == 0 ? 0 : 1;
    EXPECT_EQ(memo.depth.hits() - d0, expect_frames) << "window " << k;
    EXPECT_EQ(memo.pose.hits() - p0, expect_pairs) << "window " << k;
    EXPECT_EQ(memo.phi.hits() - f0, expect_frames) << "window " << k;
  }
  std::printf("stream of 4 windows: worst relative difference to computing everything %.3g\n",
              worst);
  EXPECT_LT(worst, 1e-5);
  EXPECT_EQ(computing.forward_memo().depth.size(), 0u);  // reuse_forwards false: unused
  EXPECT_EQ(memo.depth.size(), 6u);                      // the 6 newest of 6 frames

  // Fine-tuning (a large step, accepted whatever the guard sees): after it, the memo holds
  // only what the new weights computed, so the window after the update is the same with
  // and without the memo, and differs from what the old weights gave.
  AdaptationConfig t = fine_tune_config("test_memo", 1e-3);
  t.guard_threshold = 1e9;
  t.snapshot_every = 0;
  t.use_given_poses = false;
  OnlineAdapter tuning(t);
  const LossTerms before = tuning.evaluate(frames[3], frames[4], frames[5]);
  tuning.process(frames[0], frames[1], frames[2]);  // held out
  const WindowResult u = tuning.process(frames[2], frames[3], frames[4]);
  ASSERT_TRUE(u.updated) << u.note;
  const LossTerms next = tuning.evaluate(frames[3], frames[4], frames[5]);
  tuning.forward_memo().clear();
  const LossTerms fresh = tuning.evaluate(frames[3], frames[4], frames[5]);
  const double d_next =
      std::abs(next.total.item<double>() - fresh.total.item<double>()) / fresh.total.item<double>();
  const double d_step = std::abs(before.total.item<double>() - fresh.total.item<double>()) /
                        fresh.total.item<double>();
  std::printf("after a step: with the memo %.3g, the old weights' window %.3g (relative)\n", d_next,
              d_step);
  EXPECT_LT(d_next, 1e-5);
  EXPECT_GT(d_step, 1e-3);  // the step changed the objective: a stale memo would show
}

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

// The depth guard: the first held-out window's reference frame is the anchor; after an
// update the drift is the mean |log(adapted / offline depth)| on it, less its median (the
// shipped relative model: scale-free), here recomputed from the two models' depth by hand;
// an update that drifts more than drift_limit is rolled back and says so.
TEST(Adaptation, DepthGuardMeasuresTheDriftAndRollsBackBeyondTheLimit) {
  configure_threads(0);
  AdaptationConfig c = fine_tune_config("test_drift", 1e-5);
  c.anchor_frames = 1;
  OnlineAdapter a(c);
  const auto frames = synthetic_frames(a, 5);
  a.process(frames[0], frames[1], frames[2]);  // held out: frames[1] becomes the anchor
  EXPECT_EQ(a.anchors(), 1u);
  const WindowResult u = a.process(frames[1], frames[2], frames[3]);
  ASSERT_TRUE(u.updated) << u.note;
  ASSERT_TRUE(std::isfinite(u.drift));
  EXPECT_GT(u.drift, 0.0);
  EXPECT_DOUBLE_EQ(a.drift(), u.drift);

  DepthModel offline = DepthModel::load(kModel);
  const torch::Tensor d_o = offline.infer(frames[1].image).depth.flatten();
  const torch::Tensor d_a = a.snapshot()->infer(frames[1].image).depth.flatten();
  std::vector<double> r(size_t(d_o.numel()));
  for (int64_t i = 0; i < d_o.numel(); ++i)
    r[size_t(i)] = std::log(d_a[i].item<double>()) - std::log(d_o[i].item<double>());
  std::vector<double> sorted = r;
  std::sort(sorted.begin(), sorted.end());
  const double med = sorted[(sorted.size() - 1) / 2];
  double mean = 0;
  for (double x : r) mean += std::abs(x - med) / double(r.size());
  EXPECT_NEAR(u.drift, mean, 1e-4 * mean + 1e-7);
  std::printf("drift after one step at 1e-5: %.6f (by hand %.6f)\n", u.drift, mean);

  // The same stream with a limit below that drift: the update is rolled back.
  c.drift_limit = 0.5 * u.drift;
  c.registry_key = "test_drift_limited";
  OnlineAdapter b(c);
  const int64_t step0 = b.step();
  const double w0 = weights_sum(b.trainer());
  b.process(frames[0], frames[1], frames[2]);
  const WindowResult v = b.process(frames[1], frames[2], frames[3]);
  EXPECT_TRUE(v.rolled_back);
  EXPECT_FALSE(v.updated);
  EXPECT_NE(v.note.find("depth drifted"), std::string::npos) << v.note;
  EXPECT_NEAR(v.drift, u.drift, 1e-6 + 1e-4 * u.drift);  // the same step, measured the same
  EXPECT_EQ(b.step(), step0);
  EXPECT_DOUBLE_EQ(weights_sum(b.trainer()), w0);
  EXPECT_EQ(b.drift(), 0.0);
  EXPECT_EQ(ModelRegistry::instance().version("test_drift_limited"), 0u);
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
  // It was handed over packed at the card's size: its first forward there meets no
  // convolution size (without that forward in the hand-off: 30, the packed convolutions).
  const int64_t sizes0 = PackedConv::sizes_met_on_this_thread();
  const torch::Tensor theirs = p.model->infer(frames[2].image).disp;
  EXPECT_EQ(PackedConv::sizes_met_on_this_thread() - sizes0, 0);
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

namespace {

// The files of `dir` whose name contains `part`.
std::vector<fs::path> files_with(const fs::path& dir, const std::string& part) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().filename().string().find(part) != std::string::npos) out.push_back(e.path());
  }
  return out;
}

// The largest element-wise difference between two states (same model): 0 when equal.
double state_difference(const TrainerState& a, const TrainerState& b) {
  if (a.tensors.size() != b.tensors.size()) return INFINITY;
  double worst = 0;
  for (size_t i = 0; i < a.tensors.size(); ++i) {
    if (a.tensors[i].sizes() != b.tensors[i].sizes()) return INFINITY;
    worst = std::max(worst, (a.tensors[i].to(torch::kFloat64) - b.tensors[i].to(torch::kFloat64))
                                .abs()
                                .max()
                                .item<double>());
  }
  return worst;
}

}  // namespace

// A child process writes checkpoints of distinct steps in a loop, each step with weights of
// its own (a marker weight = the step), and reports each finished save on a pipe; it is
// killed with SIGKILL while a write is under way (its own temporary file exists), 0, 30 and
// 150 ms after that write began. Then: every file under a final name loads and holds the
// step its name says; a restart resumes from the last save the child reported finished
// (or the one after it, when the kill fell between its rename and its report) with exactly
// the weights written at that step; and with a half-written file under a newer final name
// (what a writer without temporary file + rename leaves) it passes over that file, names
// it, and takes the next.
TEST(Adaptation, CheckpointKilledMidWriteLeavesTheNewestFinishedOneToResumeFrom) {
  const fs::path dir = rcvc_test::fresh_dir("adapt_ckpt");
  AdaptationConfig c;
  c.model_path = kModel;
  c.checkpoint_dir = dir.string();
  OnlineAdapter a(c);
  {
    torch::NoGradGuard no_grad;  // weights and statistics no model file has
    for (auto& p : a.trainer().parameters()) p.mul_(1.01).add_(1e-3);
    for (auto& b : a.trainer().buffers()) {
      if (b.is_floating_point()) b.mul_(1.02);
    }
  }
  torch::Tensor marker_param = a.trainer().depth().decoder()->parameters().back();
  ASSERT_EQ(marker_param.scalar_type(), torch::kFloat32);
  float* marker = marker_param.data_ptr<float>();
  // Step s: the trainer's step and the marker weight (a plain store: the forked child runs
  // no torch kernel for it).
  auto set_step = [&](int64_t s) {
    a.trainer().restore_step(s);
    *marker = static_cast<float>(s);
  };
  auto expected_state = [&](int64_t s) {
    set_step(s);
    return a.trainer().state();
  };
  auto step_prefix = [](int64_t s) {
    char p[40];
    std::snprintf(p, sizeof(p), "adapt_step%08lld_", static_cast<long long>(s));
    return std::string(p);
  };
  const int64_t base = a.step() + 1;
  set_step(base);
  const std::string first = a.save_checkpoint();
  ASSERT_TRUE(fs::exists(first));
  const uintmax_t full_size = fs::file_size(first);
  int64_t newest = base;
  int round = 0, saves_finished = 1;  // with `first`
  // Round r: the child is killed 0, 30 or 150 ms after it began its (r+1)-th save, r
  // saves having finished.
  for (int delay_ms : {0, 30, 150}) {
    const int saves_before = round;
    ++round;
    ASSERT_TRUE(files_with(dir, ".tmp.").empty()) << "a leftover of the round before";
    int fds[2];
    ASSERT_EQ(::pipe(fds), 0);
    const int64_t round_base = base + 1000 * round;
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      // A save runs no parallel torch op, so a forked child of this multi-threaded process
      // may run it.
      ::close(fds[0]);
      for (int64_t s = round_base;; ++s) {
        set_step(s);
        a.save_checkpoint();
        if (::write(fds[1], &s, sizeof(s)) != sizeof(s)) ::_exit(3);
      }
    }
    ::close(fds[1]);
    int64_t reported = -1, s = 0;
    const auto t0 = std::chrono::steady_clock::now();
    auto timed_out = [&] {
      return std::chrono::steady_clock::now() - t0 > std::chrono::seconds(120);
    };
    for (int k = 0; k < saves_before && !timed_out(); ++k) {
      pollfd pfd{fds[0], POLLIN, 0};
      if (::poll(&pfd, 1, 120000) == 1 && ::read(fds[0], &s, sizeof(s)) == sizeof(s)) {
        reported = s;
        ++saves_finished;
      }
    }
    EXPECT_EQ(reported, saves_before > 0 ? round_base + saves_before - 1 : -1);
    // Wait until this child is inside its next write (its temporary file exists), then
    // kill it.
    const std::string own_tmp = ".tmp." + std::to_string(pid);
    const std::string next_prefix = step_prefix(round_base + saves_before);
    bool mid_write = false;
    while (!mid_write && !timed_out()) {
      for (const auto& f : files_with(dir, own_tmp))
        mid_write = mid_write || f.filename().string().rfind(next_prefix, 0) == 0;
      if (!mid_write) std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms));
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
    EXPECT_TRUE(mid_write) << "the child never started its next write";
    EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL);
    while (::read(fds[0], &s, sizeof(s)) == sizeof(s)) {
      reported = s;
      ++saves_finished;
    }
    ::close(fds[0]);
    // Killed inside a write: its temporary file is still there (not yet renamed).
    const std::vector<fs::path> killed = files_with(dir, own_tmp);
    EXPECT_EQ(killed.size(), 1u) << "delay " << delay_ms << " ms: not killed mid-write";
    // The newest finished checkpoint: the last one reported, or the one after it when the
    // kill came between its rename and the report.
    int64_t expected = reported >= 0 ? reported : newest;
    const int64_t next = reported >= 0 ? reported + 1 : round_base;
    for (const auto& f : files_with(dir, step_prefix(next))) {
      if (f.filename().string().find(".tmp.") == std::string::npos) expected = next;
    }
    if (expected == next) ++saves_finished;  // renamed, killed before its report
    newest = expected;
    std::printf("round %d (killed %d ms into save %d): %lld saves finished, newest step %lld\n",
                round, delay_ms, saves_before + 1,
                reported >= 0 ? static_cast<long long>(reported - round_base + 1) : 0LL,
                static_cast<long long>(expected));

    // Every file under a final name is whole and holds the step its name says.
    int finished = 0;
    for (const auto& e : fs::directory_iterator(dir)) {
      const std::string name = e.path().filename().string();
      if (name.find(".tmp.") != std::string::npos) continue;
      ++finished;
      try {
        const Checkpoint ck = Checkpoint::load(e.path().string());
        EXPECT_EQ(name.rfind(step_prefix(std::stoll(ck.card.extra.at("step"))), 0), 0u) << name;
      } catch (const std::exception& ex) {
        ADD_FAILURE() << name << " does not load: " << ex.what();
      }
    }
    EXPECT_EQ(finished, saves_finished);
    EXPECT_NO_THROW(Checkpoint::load(first));

    // A restart resumes from the newest finished checkpoint, with its weights.
    const TrainerState want = expected_state(expected);
    c.resume = true;
    {
      OnlineAdapter resumed(c);
      EXPECT_EQ(resumed.step(), expected);
      EXPECT_EQ(
          fs::path(resumed.resumed_from()).filename().string().rfind(step_prefix(expected), 0), 0u)
          << resumed.resumed_from();
      EXPECT_TRUE(resumed.resume_skipped().empty());
      const double diff = state_difference(resumed.trainer().state(), want);
      EXPECT_EQ(diff, 0.0) << "resumed weights differ from those saved at step " << expected;
      if (round == 1)
        std::printf("resumed vs saved weights and statistics: max |diff| %.3g\n", diff);
    }
    // The newest is damaged (a half-written file under a newer final name): it is passed
    // over and named, and the one before it is taken. (Last round only: a restart costs.)
    if (round < 3) {
      for (const auto& k : killed) fs::remove(k);
      continue;
    }
    const fs::path damaged = dir / (step_prefix(expected + 1) + "20991231T235959Z.rcvc");
    if (!killed.empty()) {
      fs::copy_file(killed[0], damaged);
    } else {
      fs::copy_file(first, damaged);
    }
    fs::resize_file(damaged, std::min<uintmax_t>(fs::file_size(damaged), full_size * 2 / 3));
    {
      OnlineAdapter resumed(c);
      EXPECT_EQ(resumed.step(), expected);
      ASSERT_EQ(resumed.resume_skipped().size(), 1u);
      EXPECT_EQ(resumed.resume_skipped()[0].rfind(damaged.string() + ": ", 0), 0u)
          << resumed.resume_skipped()[0];
      EXPECT_EQ(state_difference(resumed.trainer().state(), want), 0.0);
    }
    c.resume = false;
    // Clean up this round's leftovers: the damaged file and the killed child's temporary.
    fs::remove(damaged);
    for (const auto& k : killed) fs::remove(k);
  }
  fs::remove_all(dir);
}

// Resume takes the newest checkpoint that loads, names the newer damaged ones it passed
// over, and starts from the weights that were saved (not the ~model file's).
TEST(Adaptation, ResumeSkipsADamagedNewerCheckpointNamesItAndLoadsTheSavedWeights) {
  const fs::path dir =
      fs::temp_directory_path() / ("rcvc_adapt_resume_" + std::to_string(getpid()));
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
  EXPECT_EQ(resumed.resume_skipped()[0].rfind(damaged + ": ", 0), 0u)
      << resumed.resume_skipped()[0];
  // The same weights as the adapter that saved them, unlike the model file's.
  const torch::Tensor image =
      torch::rand({1, 3, 96, 320}, torch::TensorOptions().dtype(torch::kFloat32));
  torch::Tensor d_saved, d_resumed, d_file;
  {
    c10::InferenceMode guard;
    d_saved = a.snapshot()->infer(image).depth;
    d_resumed = resumed.snapshot()->infer(image).depth;
    d_file = DepthModel::load(kModel).infer(image).depth;
  }
  const double same = (d_saved - d_resumed).abs().max().item<double>();
  const double moved = (d_saved - d_file).abs().max().item<double>();
  std::printf("resumed vs saved weights: max |depth diff| %.2e; vs the model file %.2e\n", same,
              moved);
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

// The real hand-off raced against inference: a reader thread runs inference on whatever
// the registry holds, as the depth nodelet does, while the adapter fine-tunes and hands
// off a snapshot after every accepted step on this thread. Every output the reader got
// equals the output of the adapter's own network as it was when that version was handed
// off (computed here right after each window, unfolded batch norm): no read saw a model
// between two versions, or weights still being written.
TEST(Adaptation, HandOffRacedAgainstInferenceServesWholeVersions) {
  configure_threads(1);
  OnlineAdapter a(fine_tune_config("test_handoff_race", 1e-5));
  const auto frames = synthetic_frames(a, 9);
  const torch::Tensor x = frames[4].image;
  ModelRegistry& reg = ModelRegistry::instance();
  std::map<uint64_t, double> expected;  // version -> the adapter network's disparity sum
  auto adapter_output = [&] {
    torch::NoGradGuard g;
    a.trainer().depth().eval();
    return a.trainer().depth().forward(x).disp[0].sum().item<double>();
  };
  std::atomic<bool> stop{false};
  std::vector<std::pair<uint64_t, double>> seen;  // the reader's (version, output)
  std::atomic<size_t> reads{0};                   // seen.size(), for this thread
  std::thread reader([&] {
    c10::InferenceMode guard;
    while (!stop) {
      const PublishedModel p = reg.get("test_handoff_race");
      if (!p.model) {
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
        continue;
      }
      seen.push_back({p.version, p.model->infer(x).disp.sum().item<double>()});
      ++reads;
    }
  });
  int handoffs = 0;
  for (size_t i = 0; i + 2 < frames.size(); ++i) {
    const WindowResult r = a.process(frames[i], frames[i + 1], frames[i + 2]);
    if (!r.snapshot) continue;
    ++handoffs;
    expected[r.weights_version] = adapter_output();
  }
  // Let the reader see the last version too.
  const size_t n_before = reads;
  const auto t0 = std::chrono::steady_clock::now();
  while (reads < n_before + 3 && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(30))
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  stop = true;
  reader.join();

  std::set<uint64_t> versions;
  int bad = 0;
  double worst = 0;
  for (const auto& [v, out] : seen) {
    versions.insert(v);
    ASSERT_TRUE(expected.count(v)) << "the reader saw version " << v << ", never handed off";
    const double rel = std::abs(out - expected[v]) / std::abs(expected[v]);
    worst = std::max(worst, rel);
    bad += rel > 1e-4;
  }
  std::printf(
      "hand-off race: %d hand-offs, %zu reads over %zu versions, worst relative "
      "difference to the adapter's network %.2e\n",
      handoffs, seen.size(), versions.size(), worst);
  EXPECT_GE(handoffs, 2);
  EXPECT_GE(versions.size(), 2u);  // the reads did span hand-offs
  EXPECT_EQ(bad, 0);
  // Versions differ by more than the bound: a read of the wrong version would show.
  for (auto it = expected.begin(); std::next(it) != expected.end(); ++it)
    EXPECT_GT(std::abs(std::next(it)->second - it->second) / std::abs(it->second), 1e-4)
        << "versions " << it->first << " and " << std::next(it)->first << " give the same output";
}
