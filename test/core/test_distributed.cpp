// Data-parallel training on c10d/Gloo over loopback: the distributed sampler, bucketed
// gradient averaging, 2 rcvc_train ranks against one process with the same global batch
// (identical weights on every rank after every step, the same loss curve, disjoint
// samples), and a rank killed mid-run making the other exit with a message in time.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <thread>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/train/dataset.h"
#include "rcvc_depth/core/train/distributed.h"
#include "rcvc_depth/core/train/trainer.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

namespace {

using rcvc_test::spawn;
using rcvc_test::wait_for;

std::string slurp(const std::string& path) { return rcvc_test::read_bytes(path); }

// Every parameter and buffer of two checkpoints of the same model: the largest
// difference of the weights, and the root-mean-square of the differences.
struct WeightDiff {
  double max_abs = 0, rms = 0;
};

WeightDiff weight_diff(const Checkpoint& a, const Checkpoint& b) {
  WeightDiff d;
  double sq = 0, n = 0;
  EXPECT_EQ(a.tensors.size(), b.tensors.size());
  for (size_t i = 0; i < std::min(a.tensors.size(), b.tensors.size()); ++i) {
    EXPECT_EQ(a.tensors[i].first, b.tensors[i].first);
    if (!a.tensors[i].second.is_floating_point()) continue;
    const torch::Tensor x = a.tensors[i].second.to(torch::kFloat64) - b.tensors[i].second.to(torch::kFloat64);
    d.max_abs = std::max(d.max_abs, x.abs().max().item<double>());
    sq += x.square().sum().item<double>();
    n += double(x.numel());
  }
  d.rms = std::sqrt(sq / std::max(n, 1.0));
  return d;
}

// Adam's moments (exp_avg and exp_avg_sq of every trained parameter) in a trainer
// resumed from `dir` (checkpoint.rcvc and the optimiser state it names).
std::vector<torch::Tensor> adam_moments(const std::string& dir) {
  TrainerConfig tc;
  tc.card.width = 96;
  tc.card.height = 64;
  Trainer t(tc);
  EXPECT_TRUE(t.resume(dir)) << dir;
  std::vector<torch::Tensor> out;
  const auto& states = t.optimizer().state();
  for (const auto& p : t.parameters()) {
    const auto it = states.find(c10::guts::to_string(p.unsafeGetTensorImpl()));
    if (it == states.end()) continue;
    const auto& a = static_cast<const torch::optim::AdamParamState&>(*it->second);
    out.push_back(a.exp_avg().to(torch::kFloat64));
    out.push_back(a.exp_avg_sq().to(torch::kFloat64));
  }
  return out;
}

struct TraceLine {
  int step = 0, rank = 0;
  double local_loss = 0, mean_loss = 0;
  uint64_t params = 0, buffers = 0;
  std::vector<size_t> samples;
};

std::vector<TraceLine> read_trace(const std::string& path) {
  std::vector<TraceLine> out;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream is(line);
    TraceLine t;
    is >> t.step >> t.rank >> t.local_loss >> t.mean_loss >> t.params >> t.buffers;
    size_t s;
    while (is >> s) t.samples.push_back(s);
    out.push_back(t);
  }
  return out;
}

class DistributedTraining : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = new std::string(rcvc_test::fresh_dir("dist").string());
    const pid_t p = spawn({RCVC_SYNTH_BIN, "--out", *root_ + "/data", "--drives", "1",
                           "--test-drives", "0", "--frames", "14", "--width", "128", "--height",
                           "64"},
                          *root_ + "/synth.log");
    ASSERT_EQ(wait_for(p, 120), 0) << slurp(*root_ + "/synth.log");
  }
  static void TearDownTestSuite() {
    fs::remove_all(*root_);
    delete root_;
  }
  // A tiny configuration: 96x64, 1 thread, small voxel grid.
  static std::vector<std::string> train_args(const std::string& out, int steps, int batch) {
    return {RCVC_TRAIN_BIN,   "--data",           *root_ + "/data", "--out",   out,
            "--width",        "96",               "--height",       "64",      "--batch-size",
            std::to_string(batch), "--max-steps", std::to_string(steps), "--workers", "1",
            "--threads",      "1",                "--checkpoint-every", "1000", "--voxels-x",
            "8",              "--voxels-y",       "6",              "--voxels-z", "8"};
  }
  static std::vector<std::string> rank_args(std::vector<std::string> a, int rank, int port,
                                            const std::string& trace) {
    for (const std::string& s : {std::string("--world-size"), std::string("2"),
                                 std::string("--rank"), std::to_string(rank),
                                 std::string("--master"), "127.0.0.1:" + std::to_string(port),
                                 std::string("--dist-timeout"), std::string("20"),
                                 std::string("--step-trace"), trace}) {
      a.push_back(s);
    }
    return a;
  }
  static std::string* root_;
};
std::string* DistributedTraining::root_ = nullptr;

}  // namespace

TEST(DistributedConfig, MasterAndEnvironment) {
  DistributedConfig c;
  parse_master("10.0.0.2:29612", &c);
  EXPECT_EQ(c.master_addr, "10.0.0.2");
  EXPECT_EQ(c.master_port, 29612);
  EXPECT_THROW(parse_master("10.0.0.2", &c), std::invalid_argument);
  EXPECT_THROW(parse_master("host:port", &c), std::invalid_argument);
  ::setenv("WORLD_SIZE", "4", 1);
  ::setenv("RANK", "3", 1);
  ::setenv("MASTER_ADDR", "node0", 1);
  ::setenv("MASTER_PORT", "1234", 1);
  const DistributedConfig e = distributed_from_env({});
  EXPECT_EQ(e.world_size, 4);
  EXPECT_EQ(e.rank, 3);
  EXPECT_EQ(e.master_addr, "node0");
  EXPECT_EQ(e.master_port, 1234);
  for (const char* v : {"WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"}) ::unsetenv(v);
  EXPECT_THROW(Distributed(DistributedConfig{2, 2}), std::invalid_argument);
}

TEST(DistributedSampler, RanksTakeDisjointSlicesOfTheGlobalBatch) {
  const std::string root = fs::temp_directory_path() / ("rcvc_sampler_" + std::to_string(::getpid()));
  fs::create_directories(root + "/splits");
  {
    std::ofstream f(root + "/splits/s.txt");
    for (int i = 1; i <= 25; ++i) f << "2026_01_01/drive " << i << " l\n";
  }
  DatasetConfig dc;
  dc.root = root;
  dc.split_file = root + "/splits/s.txt";
  const KittiDataset ds(dc);
  const int world = 3, batch = 2;
  DataLoader single(ds, batch * world, 1, 7);
  std::vector<DataLoader*> ranks;
  for (int r = 0; r < world; ++r) ranks.push_back(new DataLoader(ds, batch, 1, 7, true, r, world));
  EXPECT_EQ(ranks[0]->batches_per_epoch(), 25u / 6u);
  for (int epoch = 0; epoch < 2; ++epoch) {
    std::set<size_t> seen;
    for (size_t b = 0; b < ranks[0]->batches_per_epoch(); ++b) {
      std::multiset<size_t> all, expected;
      for (DataLoader* l : ranks) {
        for (size_t i : l->batch_indices(epoch, b)) all.insert(i);
      }
      for (size_t i : single.batch_indices(epoch, b)) expected.insert(i);
      EXPECT_EQ(all, expected);  // the union is one process's batch of B * world
      seen.insert(all.begin(), all.end());
    }
    EXPECT_EQ(seen.size(), 4u * 6u);  // disjoint over the epoch: no sample twice
  }
  // The order is reshuffled per epoch from the shared seed.
  EXPECT_NE(ranks[0]->batch_indices(0, 0), ranks[0]->batch_indices(1, 0));
  for (DataLoader* l : ranks) delete l;
  fs::remove_all(root);
}

TEST(Distributed, BucketedAveragingAndBroadcastInOneProcess) {
  // Two ranks as two threads of this process, over loopback.
  const int port = rcvc_test::free_port();  // the kernel picks a free one
  std::vector<std::vector<torch::Tensor>> params(2);
  std::vector<int> buckets(2);
  std::vector<std::string> errors(2);
  auto run = [&](int rank) {
    try {
      DistributedConfig c;
      c.world_size = 2;
      c.rank = rank;
      c.master_port = port;
      c.timeout = std::chrono::milliseconds(20000);
      c.bucket_bytes = 4000;  // 1000 floats: the tensors below make 2 buckets
      Distributed d(c);
      for (int64_t n : {600, 300, 900, 50}) {
        torch::Tensor p = torch::full({n}, double(rank + 10)).requires_grad_(true);
        p.mutable_grad() = torch::full({n}, double(1 + 2 * rank));  // 1 on rank 0, 3 on rank 1
        params[rank].push_back(p);
      }
      d.average_gradients(params[rank]);
      buckets[rank] = d.last_bucket_count();
      d.broadcast(params[rank]);
      EXPECT_NEAR(d.average({double(rank)})[0], 0.5, 1e-12);
    } catch (const std::exception& e) {
      errors[rank] = e.what();
    }
  };
  std::thread t1(run, 1);
  run(0);
  t1.join();
  ASSERT_EQ(errors[0], "");
  ASSERT_EQ(errors[1], "");
  for (int r = 0; r < 2; ++r) {
    EXPECT_EQ(buckets[r], 2);  // packed up to 1000 floats: {600, 300}, {900, 50}
    for (const auto& p : params[r]) {
      EXPECT_EQ(p.grad().min().item<double>(), 2.0);
      EXPECT_EQ(p.grad().max().item<double>(), 2.0);
      EXPECT_EQ(p.detach().max().item<double>(), 10.0);  // rank 0's values
    }
  }
}

TEST_F(DistributedTraining, TwoRanksMatchOneProcessWithTheSameGlobalBatch) {
  const std::string dir = *root_ + "/two";
  fs::create_directories(dir);
  const int port = rcvc_test::free_port(), steps = 5;
  const pid_t r0 = spawn(rank_args(train_args(dir + "/out", steps, 1), 0, port, dir + "/t0"),
                         dir + "/r0.log");
  const pid_t r1 = spawn(rank_args(train_args(dir + "/out", steps, 1), 1, port, dir + "/t1"),
                         dir + "/r1.log");
  ASSERT_EQ(wait_for(r0, 300), 0) << slurp(dir + "/r0.log");
  ASSERT_EQ(wait_for(r1, 60), 0) << slurp(dir + "/r1.log");
  std::vector<std::string> one = train_args(dir + "/single", steps, 2);
  one.push_back("--step-trace");
  one.push_back(dir + "/ts");
  ASSERT_EQ(wait_for(spawn(one, dir + "/s.log"), 300), 0) << slurp(dir + "/s.log");

  const auto t0 = read_trace(dir + "/t0"), t1 = read_trace(dir + "/t1"),
             ts = read_trace(dir + "/ts");
  ASSERT_EQ(t0.size(), size_t(steps));
  ASSERT_EQ(t1.size(), size_t(steps));
  ASSERT_EQ(ts.size(), size_t(steps));
  std::set<size_t> all;
  double worst = 0;
  for (int i = 0; i < steps; ++i) {
    // (a) bit-identical weights and batch-norm statistics on both ranks after each step.
    EXPECT_EQ(t0[i].params, t1[i].params) << "step " << i + 1;
    EXPECT_EQ(t0[i].buffers, t1[i].buffers) << "step " << i + 1;
    EXPECT_EQ(t0[i].mean_loss, t1[i].mean_loss);
    // (c) disjoint samples whose union is the single process's batch.
    ASSERT_EQ(t0[i].samples.size(), 1u);
    ASSERT_EQ(t1[i].samples.size(), 1u);
    EXPECT_NE(t0[i].samples[0], t1[i].samples[0]);
    EXPECT_EQ((std::set<size_t>{t0[i].samples[0], t1[i].samples[0]}),
              (std::set<size_t>(ts[i].samples.begin(), ts[i].samples.end())));
    all.insert(t0[i].samples[0]);
    all.insert(t1[i].samples[0]);
    // (b) the loss curve of the global batch: equal within 1 %. Not bit-equal because
    // batch norm normalises over each rank's own batch (1 snippet) in training mode.
    worst = std::max(worst, std::abs(t0[i].mean_loss - ts[i].mean_loss) / ts[i].mean_loss);
  }
  std::printf("2 ranks vs 1 process, batch 2: largest relative loss difference %.2e\n", worst);
  EXPECT_LT(worst, 0.01);
  EXPECT_EQ(all.size(), size_t(2 * steps));
  // Rank 0 alone logs: log.csv has one line per step.
  const std::string csv = slurp(dir + "/out/log.csv");
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), steps + 1);
}

// With batch norm frozen (--freeze-batch-norm: running statistics, no batch statistics)
// and L_DF as the plain squared error (--plain-df: the default divides by the feature
// variance averaged over the batch, so a batch of 2 is not the mean of two batches of 1;
// with it the losses differed by 0.35 %), the objective is a mean over the samples and a
// step of 2 ranks x batch 1 is the step of 1 process x batch 2 up to float rounding: after
// 3 steps rank 0's checkpoint holds the single process's weights, and its optimiser state
// the same Adam moments. The moments are what catches a wrong average: Adam's step
// m / sqrt(v) hardly changes when every gradient is doubled (a sum instead of the mean),
// its first moment doubles.
TEST_F(DistributedTraining, TwoRanksWithFrozenBatchNormEndWithTheWeightsOfOneProcess) {
  const std::string dir = *root_ + "/frozen";
  fs::create_directories(dir);
  const int port = rcvc_test::free_port(), steps = 3;
  auto frozen = [](std::vector<std::string> a) {
    a.push_back("--freeze-batch-norm");
    a.push_back("--plain-df");
    return a;
  };
  const pid_t r0 = spawn(rank_args(frozen(train_args(dir + "/out", steps, 1)), 0, port, dir + "/t0"),
                         dir + "/r0.log");
  const pid_t r1 = spawn(rank_args(frozen(train_args(dir + "/out", steps, 1)), 1, port, dir + "/t1"),
                         dir + "/r1.log");
  ASSERT_EQ(wait_for(r0, 300), 0) << slurp(dir + "/r0.log");
  ASSERT_EQ(wait_for(r1, 60), 0) << slurp(dir + "/r1.log");
  std::vector<std::string> one = frozen(train_args(dir + "/single", steps, 2));
  one.push_back("--step-trace");
  one.push_back(dir + "/ts");
  ASSERT_EQ(wait_for(spawn(one, dir + "/s.log"), 300), 0) << slurp(dir + "/s.log");
  // The weights before the first step: one step at learning rate 0 (frozen statistics).
  std::vector<std::string> start = frozen(train_args(dir + "/start", 1, 2));
  start.push_back("--learning-rate");
  start.push_back("0");
  ASSERT_EQ(wait_for(spawn(start, dir + "/0.log"), 300), 0) << slurp(dir + "/0.log");

  const Checkpoint c2 = Checkpoint::load(dir + "/out/checkpoint.rcvc");
  const Checkpoint c1 = Checkpoint::load(dir + "/single/checkpoint.rcvc");
  const Checkpoint c0 = Checkpoint::load(dir + "/start/checkpoint.rcvc");
  EXPECT_EQ(c2.card.extra.at("step"), std::to_string(steps));
  EXPECT_EQ(c1.card.extra.at("step"), std::to_string(steps));
  const WeightDiff ranks_vs_one = weight_diff(c2, c1), moved = weight_diff(c1, c0);
  const std::vector<torch::Tensor> m2 = adam_moments(dir + "/out"), m1 = adam_moments(dir + "/single");
  ASSERT_EQ(m2.size(), m1.size());
  ASSERT_FALSE(m1.empty());
  // Per tensor: the largest |difference| relative to the moment's largest entry; over all
  // tensors: the norm of the differences relative to the norm of the moments.
  double worst_m = 0, worst_v = 0, dm2 = 0, nm2 = 0, dv2 = 0, nv2 = 0;
  for (size_t i = 0; i < m1.size(); ++i) {
    const double scale = std::max(m1[i].abs().max().item<double>(), 1e-30);
    const double d = (m2[i] - m1[i]).abs().max().item<double>() / scale;
    const double dd = (m2[i] - m1[i]).square().sum().item<double>(),
                 nn = m1[i].square().sum().item<double>();
    if (i % 2 == 0) {
      worst_m = std::max(worst_m, d);
      dm2 += dd;
      nm2 += nn;
    } else {
      worst_v = std::max(worst_v, d);
      dv2 += dd;
      nv2 += nn;
    }
  }
  const double rel_m = std::sqrt(dm2 / nm2), rel_v = std::sqrt(dv2 / nv2);
  const auto t0 = read_trace(dir + "/t0"), ts = read_trace(dir + "/ts");
  ASSERT_EQ(t0.size(), size_t(steps));
  ASSERT_EQ(ts.size(), size_t(steps));
  double worst_loss = 0;
  for (int i = 0; i < steps; ++i) {
    EXPECT_EQ(t0[i].buffers, ts[i].buffers) << "frozen statistics moved at step " << i + 1;
    worst_loss = std::max(worst_loss, std::abs(t0[i].mean_loss - ts[i].mean_loss) / ts[i].mean_loss);
  }
  std::printf(
      "frozen batch norm, plain L_DF, 2 ranks x 1 vs 1 process x 2, %d steps: weights max "
      "|diff| %.3g, rms %.3g; the steps moved them max %.3g, rms %.3g (ratio of rms %.3g); Adam exp_avg: "
      "norm of diff / norm %.3g, per tensor max %.3g; exp_avg_sq %.3g, %.3g; loss max relative "
      "diff %.3g\n",
      steps, ranks_vs_one.max_abs, ranks_vs_one.rms, moved.max_abs, moved.rms,
      ranks_vs_one.rms / moved.rms, rel_m, worst_m, rel_v, worst_v, worst_loss);
  EXPECT_GT(moved.rms, 0.0);
  EXPECT_LT(ranks_vs_one.rms, 2e-3 * moved.rms);  // measured 2.8e-4
  // A sum instead of the mean doubles exp_avg (relative difference 1) and quadruples
  // exp_avg_sq (3).
  EXPECT_LT(rel_m, 1e-3);
  EXPECT_LT(rel_v, 1e-3);
  EXPECT_LT(worst_m, 1e-2);  // measured 1.8e-3
  EXPECT_LT(worst_v, 1e-2);  // measured 1.4e-3
  EXPECT_LT(worst_loss, 1e-5);
}

// --resume across ranks: a rank that finds a different step (here rank 1's --out has no
// checkpoint, rank 0's one of step 1) refuses to start, naming both steps; rank 0 stops
// with it; nothing is trained, rank 0's log.csv stays as it was.
TEST_F(DistributedTraining, ARankThatResumesFromAnotherStepRefusesToStart) {
  const std::string dir = *root_ + "/refuse";
  fs::create_directories(dir);
  ASSERT_EQ(wait_for(spawn(train_args(dir + "/out0", 1, 1), dir + "/first.log"), 300), 0)
      << slurp(dir + "/first.log");
  const std::string before = slurp(dir + "/out0/log.csv");
  const int port = rcvc_test::free_port();
  auto resume = [](std::vector<std::string> a) {
    a.push_back("--resume");
    return a;
  };
  const pid_t r0 = spawn(rank_args(resume(train_args(dir + "/out0", 3, 1)), 0, port, dir + "/t0"),
                         dir + "/r0.log");
  const pid_t r1 = spawn(rank_args(resume(train_args(dir + "/out1", 3, 1)), 1, port, dir + "/t1"),
                         dir + "/r1.log");
  const int c0 = wait_for(r0, 300), c1 = wait_for(r1, 60);
  const std::string log1 = slurp(dir + "/r1.log");
  const size_t at = log1.find("rcvc_train: error");
  std::printf("rank 0 exited %d, rank 1 exited %d: %s", c0, c1,
              at == std::string::npos ? "(no error line)\n" : log1.substr(at).c_str());
  EXPECT_NE(c1, 0) << log1;
  EXPECT_NE(log1.find("rank 1 is at step 0, rank 0 at 1"), std::string::npos) << log1;
  EXPECT_NE(log1.find("every rank needs"), std::string::npos) << log1;
  EXPECT_NE(c0, 0) << slurp(dir + "/r0.log");  // rank 0 does not train alone
  EXPECT_TRUE(read_trace(dir + "/t0").empty());  // no step trained
  EXPECT_TRUE(read_trace(dir + "/t1").empty());
  EXPECT_EQ(slurp(dir + "/out0/log.csv"), before);
}

TEST_F(DistributedTraining, KillingOneRankStopsTheOtherWithAMessage) {
  const std::string dir = *root_ + "/kill";
  fs::create_directories(dir);
  const int port = rcvc_test::free_port();
  const pid_t r0 =
      spawn(rank_args(train_args(dir + "/out", 1000, 1), 0, port, dir + "/t0"), dir + "/r0.log");
  const pid_t r1 =
      spawn(rank_args(train_args(dir + "/out", 1000, 1), 1, port, dir + "/t1"), dir + "/r1.log");
  // Let them train two steps, then kill rank 1 the hard way.
  const auto start = std::chrono::steady_clock::now();
  while (read_trace(dir + "/t1").size() < 2 &&
         std::chrono::steady_clock::now() - start < std::chrono::seconds(240)) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_GE(read_trace(dir + "/t1").size(), 2u) << slurp(dir + "/r1.log");
  ::kill(r1, SIGKILL);
  const auto killed = std::chrono::steady_clock::now();
  ::waitpid(r1, nullptr, 0);
  const int code = wait_for(r0, 60);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  std::printf("rank 0 exited with %d, %.1f s after rank 1 was killed\n", code, took);
  EXPECT_EQ(code, 3) << slurp(dir + "/r0.log");
  EXPECT_LT(took, 20.0 + 10.0);  // the configured timeout, and some slack
  EXPECT_NE(slurp(dir + "/r0.log").find("distributed training stopped"), std::string::npos)
      << slurp(dir + "/r0.log");
}
