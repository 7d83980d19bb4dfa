// scripts/ablation_table.py, the ablation's table from the committed pieces: on the two tiny
// pieces in test/data/ablation (hand-chosen test abs_rel per seed and arm), the mean, the
// standard deviation over the seeds and the paired difference to the baseline with its
// standard error are checked against values computed by hand here; and --write-piece turns a
// run folder (rcvc_eval JSON files, log.csv) into a piece that the table then reads.
#include <gtest/gtest.h>

#include <string>

#include "support/test_support.h"

namespace {

std::string table(const std::string& folder, int* rc) {
  std::string out;
  *rc = rcvc_test::run(std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                           "/scripts/ablation_table.py " + folder + " 2>&1",
                       &out);
  return out;
}

// A line of the output that starts with `start` (empty when none does).
std::string line_of(const std::string& out, const std::string& start) {
  size_t at = out.find("\n" + start);
  if (at == std::string::npos) return "";
  const size_t end = out.find('\n', at + 1);
  return out.substr(at + 1, end - at - 1);
}

}  // namespace

TEST(AblationTable, MeanStdAndPairedStandardErrorOfTwoCommittedPieces) {
  int rc = -1;
  const std::string out = table(std::string(RCVC_SOURCE_DIR) + "/test/data/ablation", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("2 seeds (0, 1)"), std::string::npos) << out;
  // Baseline 0.130 / 0.140: mean 0.135, std |0.01| / sqrt(2) = 0.00707.
  EXPECT_EQ(line_of(out, "| baseline (L_ph + L_sm) | 0.1350 ± 0.0071 |").empty(), false) << out;
  // + VDA 0.150 / 0.162: mean 0.156, std 0.012 / sqrt(2) = 0.00849.
  EXPECT_EQ(line_of(out, "| + VDA | 0.1560 ± 0.0085 |").empty(), false) << out;
  // Paired differences, seed by seed; SE = |d0 - d1| / 2 for two seeds.
  // + DFA: -0.005, -0.001 -> mean -0.003, SE 0.002: within 2 SE (not bold).
  EXPECT_EQ(line_of(out, "| + DFA | -0.003 (0.002) |").empty(), false) << out;
  // + VDA: +0.020, +0.022 -> +0.021, SE 0.001: beyond 2 SE and beyond t(1) = 12.71 SE.
  EXPECT_EQ(line_of(out, "| + VDA | **+0.021 (0.001) †** |").empty(), false) << out;
  // + DFA + VDA: -0.010, +0.012 -> +0.001, SE 0.011: within.
  EXPECT_EQ(line_of(out, "| + DFA + VDA | +0.001 (0.011) |").empty(), false) << out;
  // + PC: +0.005, +0.009 -> +0.007, SE 0.002: beyond 2 SE, within t(1).
  EXPECT_EQ(line_of(out, "| + PC (L_pc in place of VDA) | **+0.007 (0.002)** |").empty(), false)
      << out;
  // Step times 1.0 / 1.2 and 2.0 / 2.2 s: 1.10 and 2.10, 1.91 x the baseline.
  EXPECT_EQ(line_of(out, "| + DFA + VDA | 2.10 | 1.91 |").empty(), false) << out;
}

TEST(AblationTable, WritesAPieceFromARunFolderThatTheTableReads) {
  const auto dir = rcvc_test::fresh_dir("rcvc_ablation_piece");
  const auto runs = dir / "runs";
  const char* arms[] = {"baseline", "dfa", "vda", "dfa_vda", "pc"};
  for (int k = 0; k < 10; ++k) {  // known poses, then PoseNet's (posenet_<arm>, +0.1)
    const int a = k % 5;
    const auto run = runs / "s3" / ((k < 5 ? "" : "posenet_") + std::string(arms[a]));
    rcvc_test::fs::create_directories(run / "eval");
    // log.csv past the 600-step warm-up: (1 + a / 4) s a step, then a resume's clock restart.
    std::string csv = "step,total,seconds\n";
    double t = 0;
    for (int s = 598; s <= 610; ++s) {
      csv += std::to_string(s) + ",0.1," + std::to_string(t) + "\n";
      t += 1.0 + 0.25 * a;
    }
    csv += "611,0.1,0.5\n";
    rcvc_test::write_bytes(run / "log.csv", csv);
    for (const char* town : {"synth", "unseen", "val"}) {
      for (const char* scaling : {"median", "metres"}) {
        const double v = 0.1 + 0.01 * a + (k < 5 ? 0.0 : 0.1);
        rcvc_test::write_bytes(
            run / "eval" / (std::string("1000_") + town + "_" + scaling + ".json"),
            "{\"subsets\": {\"all\": {\"abs_rel\": " + std::to_string(v) +
                ", \"sq_rel\": 1, \"rmse\": 5, \"rmse_log\": 0.2, \"a1\": 0.9, \"a2\": 0.95,"
                " \"a3\": 0.98}, \"motion\": {\"abs_rel\": 0.2}, \"static\": {\"abs_rel\": 0.3}}}");
      }
    }
  }
  rcvc_test::fs::create_directories(dir / "pieces");
  std::string out;
  const int rc = rcvc_test::run(std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                                    "/scripts/ablation_table.py " + runs.string() +
                                    " --seed 3 --threads 2 --config " + RCVC_SOURCE_DIR +
                                    "/config/train_metric.yaml --write-piece " +
                                    (dir / "pieces" / "seed3.json").string() + " 2>&1",
                                &out);
  ASSERT_EQ(rc, 0) << out;
  const std::string piece = rcvc_test::read_bytes(dir / "pieces" / "seed3.json");
  EXPECT_NE(piece.find("\"seed\": 3"), std::string::npos) << piece;
  EXPECT_NE(piece.find("\"commit\": \""), std::string::npos) << piece;
  EXPECT_NE(piece.find("\"synth\": \"--drives 14 --test-drives 2 --frames 200 --seed 1\""),
            std::string::npos)
      << piece;  // the towns' seeds, from scripts/train_lib.sh
  EXPECT_NE(piece.find("cross_view_warmup: 600"), std::string::npos);  // the config, whole

  int trc = -1;
  const std::string t = table((dir / "pieces").string(), &trc);
  ASSERT_EQ(trc, 0) << t;
  EXPECT_NE(t.find("1 seeds (3)"), std::string::npos) << t;
  EXPECT_EQ(line_of(t, "| + DFA + VDA | 0.1300 |").empty(), false) << t;  // one seed: no spread
  // The median step after the warm-up: 1.75 s for + DFA + VDA (a = 3), 1.75 x the baseline.
  EXPECT_EQ(line_of(t, "| + DFA + VDA | 1.75 | 1.75 |").empty(), false) << t;
  EXPECT_NE(t.find("PoseNet's poses (the paper's setting: relative depth, Adam 2e-5)\n\nablation_table: no stage"),
            std::string::npos)
      << t;  // no PoseNet piece yet

  // The same seed's PoseNet runs as a piece of their own (ablation.sh --seed 3 --poses posenet).
  const std::string base = std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                           "/scripts/ablation_table.py " + runs.string() +
                           " --seed 3 --threads 2 --config " + RCVC_SOURCE_DIR +
                           "/config/train_metric.yaml --write-piece " +
                           (dir / "pieces" / "seed3_posenet.json").string();
  ASSERT_EQ(rcvc_test::run(base + " --poses posenet 2>&1", &out), 0) << out;
  EXPECT_NE(rcvc_test::read_bytes(dir / "pieces" / "seed3_posenet.json").find("\"poses\": \"posenet\""),
            std::string::npos);
  EXPECT_NE(rcvc_test::read_bytes(dir / "pieces" / "seed3.json").find("\"poses\": \"dataset\""),
            std::string::npos);
  const std::string t2 = table((dir / "pieces").string(), &trc);
  ASSERT_EQ(trc, 0) << t2;
  const size_t pn = t2.find("# PoseNet's poses");
  ASSERT_NE(pn, std::string::npos) << t2;
  EXPECT_EQ(line_of(t2.substr(0, pn), "| + DFA + VDA | 0.1300 |").empty(), false) << t2;
  EXPECT_EQ(line_of(t2.substr(pn), "| + DFA + VDA | 0.2300 |").empty(), false) << t2;
  EXPECT_NE(rcvc_test::run(base + " --poses sometimes 2>&1", &out), 0) << out;
}
