// `rcvc_train --resume` through the tool, on a tiny configuration (96x64, 1 thread, batch
// 2, checkpoint every 2 steps, 5 steps): a run killed with SIGKILL between two
// checkpoints, resumed, stopped with SIGINT (Ctrl-C: it saves and exits) and resumed
// again to the end writes the same log.csv (one row per step, the same values) and ends
// with the same weights and batch-norm running statistics as one uninterrupted run.
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;
using rcvc_test::read_bytes;
using rcvc_test::spawn;
using rcvc_test::wait_for;

namespace {

// log.csv as rows of cells, the header first.
std::vector<std::vector<std::string>> read_csv(const fs::path& path) {
  std::vector<std::vector<std::string>> rows;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> r;
    std::istringstream is(line);
    std::string cell;
    while (std::getline(is, cell, ',')) r.push_back(cell);
    rows.push_back(r);
  }
  return rows;
}

size_t data_rows(const fs::path& csv) {
  const auto rows = read_csv(csv);
  return rows.empty() ? 0 : rows.size() - 1;
}

int64_t checkpoint_step(const fs::path& dir) {
  const Checkpoint c = Checkpoint::load((dir / "checkpoint.rcvc").string());
  return std::stoll(c.card.extra.at("step"));
}

class TrainResume : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = new fs::path(rcvc_test::fresh_dir("train_resume"));
    const pid_t p = spawn({RCVC_SYNTH_BIN, "--out", (*root_ / "data").string(), "--drives", "1",
                           "--test-drives", "0", "--frames", "10", "--width", "128", "--height",
                           "64"},
                          (*root_ / "synth.log").string());
    ASSERT_EQ(wait_for(p, 120), 0) << read_bytes(*root_ / "synth.log");
  }
  static void TearDownTestSuite() {
    fs::remove_all(*root_);
    delete root_;
  }
  static std::vector<std::string> args(const fs::path& out, bool resume) {
    std::vector<std::string> a = {RCVC_TRAIN_BIN, "--data", (*root_ / "data").string(),
                                  "--out", out.string(), "--width", "96", "--height", "64",
                                  "--batch-size", "2", "--max-steps", "5", "--workers", "1",
                                  "--threads", "1", "--checkpoint-every", "2", "--voxels-x", "8",
                                  "--voxels-y", "6", "--voxels-z", "8", "--seed", "3"};
    if (resume) a.push_back("--resume");
    return a;
  }
  // Runs rcvc_train (extra arguments `more`) until the file `watch` has `lines` lines,
  // then sends `sig`; returns how it ended (wait_for's value, -2: it ended before).
  static int run_until(const fs::path& out, bool resume, std::vector<std::string> more,
                       const fs::path& watch, size_t lines, int sig, const std::string& log) {
    std::vector<std::string> a = args(out, resume);
    a.insert(a.end(), more.begin(), more.end());
    const pid_t pid = spawn(a, log);
    const auto t0 = std::chrono::steady_clock::now();
    int status = 0;
    auto count = [&] {
      const std::string text = read_bytes(watch);
      return size_t(std::count(text.begin(), text.end(), '\n'));
    };
    while (count() < lines && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(300)) {
      if (::waitpid(pid, &status, WNOHANG) == pid) return -2;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    ::kill(pid, sig);
    return wait_for(pid, 300);
  }
  static fs::path* root_;
};
fs::path* TrainResume::root_ = nullptr;

}  // namespace

TEST_F(TrainResume, KilledInterruptedAndResumedRunEqualsAnUninterruptedOne) {
  const fs::path straight = *root_ / "straight", resumed = *root_ / "resumed";
  ASSERT_EQ(wait_for(spawn(args(straight, false), (*root_ / "straight.log").string()), 600), 0)
      << read_bytes(*root_ / "straight.log");

  // (1) SIGKILL once step 3's row is written: the last checkpoint is step 2's, log.csv
  // has a row (step 3) the checkpoint does not cover.
  const std::string log1 = (*root_ / "run1.log").string();
  EXPECT_EQ(run_until(resumed, false, {}, resumed / "log.csv", 1 + 3, SIGKILL, log1),
            128 + SIGKILL)
      << read_bytes(log1);
  const int64_t killed_at = checkpoint_step(resumed);
  const size_t rows_at_kill = data_rows(resumed / "log.csv");
  std::printf("killed: checkpoint at step %lld, log.csv %zu rows\n",
              static_cast<long long>(killed_at), rows_at_kill);
  EXPECT_EQ(killed_at % 2, 0);
  EXPECT_GT(int64_t(rows_at_kill), killed_at);  // a row after the checkpoint

  // (2) --resume, Ctrl-C once it has trained a step (its --step-trace has a line): it
  // saves at the step it stops at and exits 0.
  const std::string log2 = (*root_ / "run2.log").string();
  const fs::path trace = *root_ / "run2.trace";
  EXPECT_EQ(run_until(resumed, true, {"--step-trace", trace.string()}, trace, 1, SIGINT, log2), 0)
      << read_bytes(log2);
  const std::string out2 = read_bytes(log2);
  EXPECT_NE(out2.find("resumed from"), std::string::npos) << out2;
  const int64_t stopped_at = checkpoint_step(resumed);
  EXPECT_NE(out2.find("interrupted; checkpoint saved at step " + std::to_string(stopped_at)),
            std::string::npos)
      << out2;
  EXPECT_GT(stopped_at, killed_at);
  EXPECT_EQ(data_rows(resumed / "log.csv"), size_t(stopped_at));  // rows 1..stop, once
  std::printf("Ctrl-C: checkpoint at step %lld, log.csv %zu rows\n",
              static_cast<long long>(stopped_at), data_rows(resumed / "log.csv"));

  // (3) --resume to the end.
  const std::string log3 = (*root_ / "run3.log").string();
  ASSERT_EQ(wait_for(spawn(args(resumed, true), log3), 600), 0) << read_bytes(log3);
  EXPECT_EQ(checkpoint_step(resumed), 5);

  // log.csv: steps 1..5, each once, in order, the same values as the uninterrupted run
  // (every column but the wall-clock seconds).
  const auto a = read_csv(straight / "log.csv"), b = read_csv(resumed / "log.csv");
  ASSERT_EQ(a.size(), 6u);
  ASSERT_EQ(b.size(), 6u) << read_bytes(resumed / "log.csv");
  EXPECT_EQ(a[0], b[0]);  // header
  const size_t seconds_col = std::find(a[0].begin(), a[0].end(), "seconds") - a[0].begin();
  ASSERT_LT(seconds_col, a[0].size());
  int differing_cells = 0;
  for (size_t i = 1; i < a.size(); ++i) {
    EXPECT_EQ(b[i].at(0), std::to_string(i)) << "row " << i;
    ASSERT_EQ(a[i].size(), b[i].size());
    for (size_t c = 0; c < a[i].size(); ++c) {
      if (c == seconds_col) continue;
      if (a[i][c] != b[i][c]) {
        ++differing_cells;
        ADD_FAILURE() << "step " << i << ", " << a[0][c] << ": " << a[i][c] << " vs " << b[i][c];
      }
    }
  }
  // Weights and batch-norm running statistics: the same as the uninterrupted run's.
  const Checkpoint ca = Checkpoint::load((straight / "checkpoint.rcvc").string());
  const Checkpoint cb = Checkpoint::load((resumed / "checkpoint.rcvc").string());
  ASSERT_EQ(ca.tensors.size(), cb.tensors.size());
  double worst_weight = 0, worst_stat = 0;
  int stats = 0;
  for (size_t i = 0; i < ca.tensors.size(); ++i) {
    ASSERT_EQ(ca.tensors[i].first, cb.tensors[i].first);
    const double d = (ca.tensors[i].second.to(torch::kFloat64) -
                      cb.tensors[i].second.to(torch::kFloat64))
                         .abs()
                         .max()
                         .item<double>();
    const std::string& name = ca.tensors[i].first;
    if (name.find("running_") != std::string::npos || name.find("num_batches") != std::string::npos) {
      worst_stat = std::max(worst_stat, d);
      ++stats;
    } else {
      worst_weight = std::max(worst_weight, d);
    }
  }
  std::printf(
      "resumed (kill -9 at step %lld, Ctrl-C at %lld) vs uninterrupted, 5 steps: log.csv "
      "cells differing %d; max |weight diff| %.3g, max |batch-norm statistic diff| %.3g (%d "
      "tensors)\n",
      static_cast<long long>(killed_at), static_cast<long long>(stopped_at), differing_cells,
      worst_weight, worst_stat, stats);
  EXPECT_GT(stats, 0);
  // One thread, the same binary: the computation is deterministic, so exactly equal.
  EXPECT_EQ(worst_weight, 0.0);
  EXPECT_EQ(worst_stat, 0.0);
}
