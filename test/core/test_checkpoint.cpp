// The .rcvc checkpoint: round trip, atomic writes, clear errors for missing,
// truncated, corrupt and wrong-architecture files, and parity of Monodepth2
// checkpoints imported by scripts/import_monodepth2.py.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/nets/pose_decoder.h"
#include "rcvc_depth/core/threads.h"
#include "support/tensor_support.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

using rcvc_test::fresh_dir;
using rcvc_test::read_bytes;
using rcvc_test::write_bytes;
using rcvc_test::run;

namespace {

ModelCard card_with_layers(int layers) {
  ModelCard card;
  card.num_layers = layers;
  return card;
}

std::string error_of(const std::string& path) {
  try {
    DepthModel::load(path);
  } catch (const CheckpointError& e) {
    return e.what();
  }
  return "";
}

using rcvc_test::max_abs;

}  // namespace

// The smallest card that runs is 64x64 (the decoder reflection-pads the 1/32 map); a
// smaller one is a named error when the model is made, not a LibTorch crash on a frame.
TEST(Checkpoint, ACardBelow64PixelsIsANamedErrorAnd64Runs) {
  for (const auto& [w, h] : std::vector<std::pair<int, int>>{{64, 32}, {32, 64}, {320, 32}}) {
    ModelCard card;
    card.width = w;
    card.height = h;
    try {
      DepthModel m(card);
      ADD_FAILURE() << w << "x" << h << " was accepted";
    } catch (const CheckpointError& e) {
      EXPECT_NE(std::string(e.what()).find("too small: at least 64x64"), std::string::npos)
          << e.what();
    }
  }
  ModelCard card;
  card.width = 64;
  card.height = 64;
  DepthModel m(card);
  m.eval();
  torch::NoGradGuard no_grad;
  EXPECT_EQ(m.infer(torch::rand({1, 3, 64, 64})).depth.sizes(),
            (std::vector<int64_t>{1, 1, 64, 64}));
}

TEST(Checkpoint, RoundTripKeepsWeightsAndCard) {
  const fs::path dir = fresh_dir("roundtrip");
  ModelCard card;
  card.metric = true;
  card.depth_scale = 5.4;
  card.trained_on = "synthetic town 3";
  card.extra["note"] = "kept";
  card.focal_reference = 0.58;
  DepthModel model(card);
  model.eval();
  const std::string path = (dir / "m.rcvc").string();
  model.save(path);
  DepthModel back = DepthModel::load(path);
  EXPECT_DOUBLE_EQ(back.card().focal_reference, 0.58);
  // A card without it says nothing of it (the cards of earlier models are unchanged), and a
  // negative one is a named error.
  EXPECT_EQ(ModelCard().to_text().find("focal_reference"), std::string::npos);
  EXPECT_DOUBLE_EQ(ModelCard::parse(ModelCard().to_text(), "x").focal_reference, 0.0);
  ModelCard bad;
  bad.focal_reference = -1;
  EXPECT_THROW(bad.validate("bad.rcvc"), CheckpointError);
  EXPECT_EQ(back.card().trained_on, "synthetic town 3");
  EXPECT_TRUE(back.card().metric);
  EXPECT_DOUBLE_EQ(back.card().depth_scale, 5.4);
  EXPECT_EQ(back.card().extra.at("note"), "kept");
  torch::manual_seed(1);
  torch::Tensor x = torch::rand({1, 3, 192, 640});
  torch::NoGradGuard no_grad;
  model.fold_batch_norm();
  EXPECT_LE(max_abs(model.forward(x).disp[0], back.forward(x).disp[0]), 1e-6);

  // fp16 halves the file and stays close.
  const std::string half = (dir / "half.rcvc").string();
  model.save(half, true);
  EXPECT_LT(fs::file_size(half), fs::file_size(path) * 0.55);
  EXPECT_LE(max_abs(DepthModel::load(half).forward(x).disp[0], back.forward(x).disp[0]), 2e-3);
  fs::remove_all(dir);
}

// Weight averaging: floating tensors by their mean (hand values), counters from the last
// input, the last card with the inputs named; inputs that differ are named errors; the
// tool writes the average of two models, loadable.
TEST(Checkpoint, AverageOfCheckpointsIsTheMeanOfEachWeight) {
  auto ckpt = [](const std::string& path, std::vector<double> w, int64_t tracked, float b) {
    Checkpoint c;
    c.path = path;
    c.card.trained_on = path;
    c.tensors.emplace_back("encoder.w", torch::tensor(w, torch::kFloat32).reshape({2, 2}));
    c.tensors.emplace_back("encoder.bn.num_batches_tracked", torch::tensor(tracked));
    c.tensors.emplace_back("depth.b", torch::full({3}, b, torch::kFloat32));
    return c;
  };
  const std::vector<Checkpoint> in = {ckpt("a", {1, 2, 3, 4}, 10, 0.5f),
                                      ckpt("b", {3, 2, 1, 0}, 20, 1.5f),
                                      ckpt("c", {2, 5, -1, 0.5}, 30, -0.5f)};
  const Checkpoint avg = average_checkpoints(in);
  ASSERT_EQ(avg.tensors.size(), 3u);
  const torch::Tensor w = *avg.find("encoder.w");
  EXPECT_EQ(w.scalar_type(), torch::kFloat32);
  const std::vector<double> want = {2.0, 3.0, 1.0, 1.5};  // (1+3+2)/3, (2+2+5)/3, ...
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(w.flatten()[i].item<double>(), want[i], 1e-6) << i;
  EXPECT_EQ(avg.find("encoder.bn.num_batches_tracked")->item<int64_t>(), 30);
  EXPECT_NEAR(avg.find("depth.b")->max().item<double>(), 0.5, 1e-7);
  EXPECT_NEAR(avg.find("depth.b")->min().item<double>(), 0.5, 1e-7);
  EXPECT_EQ(avg.card.trained_on, "c");
  EXPECT_EQ(avg.card.extra.at("averaged_from"), "a b c");

  std::vector<Checkpoint> bad = in;
  bad[1].tensors[2].second = torch::zeros({4});
  try {
    average_checkpoints(bad);
    ADD_FAILURE() << "a shape mismatch was averaged";
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("b: cannot be averaged with c: 'depth.b'"),
              std::string::npos)
        << e.what();
  }
  bad = in;
  bad[0].tensors[0].first = "encoder.v";
  EXPECT_THROW(average_checkpoints(bad), CheckpointError);
  EXPECT_THROW(average_checkpoints({}), CheckpointError);

  // The tool on two differently initialised models: every weight the mean of the two.
  const fs::path dir = fresh_dir("average");
  torch::manual_seed(3);
  DepthModel(ModelCard{}).save((dir / "a.rcvc").string());
  torch::manual_seed(4);
  DepthModel(ModelCard{}).save((dir / "b.rcvc").string());
  const std::string out = (dir / "avg.rcvc").string();
  ASSERT_EQ(run(std::string(RCVC_AVERAGE_BIN) + " --out " + out + " " + (dir / "a.rcvc").string() +
                    " " + (dir / "b.rcvc").string(),
                dir / "log"),
            0)
      << read_bytes(dir / "log");
  const Checkpoint a = Checkpoint::load((dir / "a.rcvc").string());
  const Checkpoint b = Checkpoint::load((dir / "b.rcvc").string());
  const Checkpoint m = Checkpoint::load(out);
  ASSERT_EQ(m.tensors.size(), a.tensors.size());
  double worst = 0;
  int compared = 0;
  for (const auto& [name, t] : m.tensors) {
    if (!t.is_floating_point()) continue;
    worst = std::max(worst, max_abs(t, (*a.find(name) + *b.find(name)) / 2));
    ++compared;
  }
  EXPECT_GT(compared, 100);
  EXPECT_LE(worst, 1e-6);
  EXPECT_GT(max_abs(*a.find(m.tensors[0].first), *b.find(m.tensors[0].first)), 1e-3);
  EXPECT_NO_THROW(DepthModel::load(out));
  fs::remove_all(dir);
}

TEST(Checkpoint, SaveIsAtomicAndLeavesNoTemporaryFile) {
  const fs::path dir = fresh_dir("atomic");
  DepthModel model{ModelCard{}};
  const fs::path path = dir / "m.rcvc";
  model.save(path.string());
  const std::string first = read_bytes(path);
  model.save(path.string());  // overwrite in place
  int files = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++files;
    EXPECT_EQ(e.path().filename(), "m.rcvc");
  }
  EXPECT_EQ(files, 1);
  EXPECT_EQ(read_bytes(path).size(), first.size());
  // A save over the SAME file that fails half-way (no file may grow past half the size:
  // a full disk) throws naming the target, leaves the old bytes as they were and no
  // temporary file.
  {
    torch::NoGradGuard no_grad;  // other weights: the failed save would write other bytes
    for (auto& p : model.encoder()->parameters()) p.add_(0.5);
  }
  std::string err;
  {
    rcvc_test::FileSizeLimit limit(first.size() / 2);
    ASSERT_TRUE(limit.ok());
    try {
      model.save(path.string());
    } catch (const CheckpointError& e) {
      err = e.what();
    }
  }
  ASSERT_FALSE(err.empty()) << "a save past the file size limit did not fail";
  EXPECT_NE(err.find(path.string()), std::string::npos) << err;
  const bool kept = read_bytes(path) == first;
  EXPECT_TRUE(kept) << "the old file was changed by a failed save";
  EXPECT_NO_THROW(DepthModel::load(path.string()));
  files = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++files;
    EXPECT_EQ(e.path().filename(), "m.rcvc");
  }
  EXPECT_EQ(files, 1);
  std::printf("failed save over the file (limit %zu of %zu bytes): %s; old bytes %s\n",
              first.size() / 2, first.size(), err.c_str(), kept ? "kept" : "LOST");
  // An unwritable target (a missing folder) fails with the target named.
  const std::string bad = (dir / "no_such_dir" / "m.rcvc").string();
  try {
    model.save(bad);
    FAIL() << "expected CheckpointError";
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

TEST(Checkpoint, MissingTruncatedAndCorruptFilesGiveNamedErrors) {
  const fs::path dir = fresh_dir("corrupt");
  const std::string missing = (dir / "absent.rcvc").string();
  std::string err = error_of(missing);
  EXPECT_NE(err.find(missing), std::string::npos) << err;
  EXPECT_NE(err.find("missing"), std::string::npos) << err;

  DepthModel model{ModelCard{}};
  const fs::path good = dir / "good.rcvc";
  model.save(good.string());
  const std::string bytes = read_bytes(good);

  // Truncated at the end, in the middle of a tensor, and inside the header.
  for (size_t keep : {bytes.size() - 1, bytes.size() / 2, size_t{20}}) {
    const fs::path cut = dir / ("cut_" + std::to_string(keep) + ".rcvc");
    write_bytes(cut, bytes.substr(0, keep));
    err = error_of(cut.string());
    EXPECT_NE(err.find(cut.string()), std::string::npos) << err;
    EXPECT_NE(err.find("truncated"), std::string::npos) << keep << ": " << err;
  }
  // One flipped byte in the weights.
  std::string flipped = bytes;
  flipped[bytes.size() / 2] ^= 0x40;
  write_bytes(dir / "flip.rcvc", flipped);
  err = error_of((dir / "flip.rcvc").string());
  EXPECT_NE(err.find("hash mismatch"), std::string::npos) << err;
  // A pickled PyTorch file is recognised as not ours.
  write_bytes(dir / "encoder.pth", std::string("PK\x03\x04 not a checkpoint", 24));
  err = error_of((dir / "encoder.pth").string());
  EXPECT_NE(err.find("import_monodepth2.py"), std::string::npos) << err;
  fs::remove_all(dir);
}

TEST(Checkpoint, WrongArchitectureIsNamed) {
  const fs::path dir = fresh_dir("arch");
  DepthModel r34{card_with_layers(34)};
  Checkpoint ckpt;
  ckpt.card = ModelCard{};  // claims ResNet-18
  add_module_state(ckpt, *r34.encoder(), "encoder");
  add_module_state(ckpt, *r34.decoder(), "depth");
  const std::string path = (dir / "liar.rcvc").string();
  ckpt.save(path);
  const std::string err = error_of(path);
  EXPECT_NE(err.find(path), std::string::npos) << err;
  EXPECT_NE(err.find("does not match the architecture"), std::string::npos) << err;
  EXPECT_NE(err.find("unexpected: encoder.layer1.2"), std::string::npos) << err;

  // A card outside the supported range is refused before any tensor is used.
  Checkpoint odd;
  odd.card.width = 100;
  EXPECT_THROW(odd.save((dir / "odd.rcvc").string()), CheckpointError);
  fs::remove_all(dir);
}

// Builds the Monodepth2 architecture in Python with random weights, saves it in
// Monodepth2's format, converts it and compares the outputs with LibTorch's.
class Monodepth2Import : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    configure_threads(0);
    dir_ = fresh_dir("m2import");
    const std::string src = RCVC_SOURCE_DIR;
    const std::string py = RCVC_PYTHON;
    ref_rc_ = run(py + " " + src + "/test/python/monodepth2_reference.py --out " + dir_.string() +
                      " --num-layers 18 --height 192 --width 640 --seed 0",
                  dir_ / "reference.log");
    import_rc_ = run(py + " " + src + "/scripts/import_monodepth2.py " + (dir_ / "model").string() +
                         " -o " + (dir_ / "model.rcvc").string() + " --trained-on 'random test'",
                     dir_ / "import.log");
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override {
    ASSERT_EQ(ref_rc_, 0) << read_bytes(dir_ / "reference.log");
    ASSERT_EQ(import_rc_, 0) << read_bytes(dir_ / "import.log");
  }
  static fs::path dir_;
  static int ref_rc_, import_rc_;
};
fs::path Monodepth2Import::dir_;
int Monodepth2Import::ref_rc_ = -1;
int Monodepth2Import::import_rc_ = -1;

TEST_F(Monodepth2Import, DepthOutputsMatchPythonWithin1e4OfRange) {
  Checkpoint ref = Checkpoint::load_tensors((dir_ / "reference.rcvc").string());
  DepthModel model = DepthModel::load((dir_ / "model.rcvc").string());
  EXPECT_EQ(model.card().source, "monodepth2-import");
  EXPECT_EQ(model.card().trained_on, "random test");
  EXPECT_FALSE(model.card().metric);
  torch::NoGradGuard no_grad;
  auto out = model.forward(*ref.find("input"));
  for (int s = 0; s < 4; ++s) {
    const torch::Tensor& expected = *ref.find("disp_" + std::to_string(s));
    const double range = (expected.max() - expected.min()).item<double>();
    ASSERT_GT(range, 0.01) << "reference disparity is degenerate at scale " << s;
    EXPECT_LE(max_abs(out.disp[s], expected) / range, 1e-4) << "scale " << s;
  }
  const torch::Tensor& depth = *ref.find("depth_0");
  const double drange = (depth.max() - depth.min()).item<double>();
  EXPECT_LE(max_abs(model.depth_from_disp(out.disp[0]), depth) / drange, 1e-4);
  // The encoder features agree too (before the decoder could hide a difference).
  auto feats = model.encoder()->forward(*ref.find("input"));
  for (int i = 0; i < 5; ++i) {
    const torch::Tensor& f = *ref.find("features_" + std::to_string(i));
    EXPECT_LE(max_abs(feats[i], f) / (f.max() - f.min()).item<double>(), 1e-4) << i;
  }
}

TEST_F(Monodepth2Import, PoseOutputsMatchPython) {
  Checkpoint ref = Checkpoint::load_tensors((dir_ / "reference.rcvc").string());
  Checkpoint ckpt = Checkpoint::load((dir_ / "model.rcvc").string());
  ResnetEncoder enc(ckpt.card.num_layers, 2);
  PoseDecoder pose(enc->num_ch_enc(), 1, 2);
  load_module_state(*enc, ckpt, "pose_encoder");
  load_module_state(*pose, ckpt, "pose");
  enc->eval();
  pose->eval();
  torch::NoGradGuard no_grad;
  auto [aa, t] = pose->forward({enc->forward(*ref.find("pose_input")).back()});
  const torch::Tensor& eaa = *ref.find("axisangle");
  const torch::Tensor& et = *ref.find("translation");
  EXPECT_GT(eaa.abs().max().item<double>(), 1e-4);
  EXPECT_LE(max_abs(aa, eaa), 1e-6 + 1e-4 * eaa.abs().max().item<double>());
  EXPECT_LE(max_abs(t, et), 1e-6 + 1e-4 * et.abs().max().item<double>());
}

TEST_F(Monodepth2Import, StateDictKeysEqualMonodepth2s) {
  std::set<std::string> python;
  std::ifstream in(dir_ / "keys.txt");
  std::string line;
  int fc = 0;
  while (std::getline(in, line)) {
    if (line.rfind("encoder.encoder.fc.", 0) == 0 ||
        line.rfind("pose_encoder.encoder.fc.", 0) == 0) {
      ++fc;  // torchvision's ImageNet classifier: saved by Monodepth2, never run
      continue;
    }
    if (!line.empty()) python.insert(line);
  }
  EXPECT_EQ(fc, 4);
  std::set<std::string> ours;
  DepthModel model{ModelCard{}};
  ResnetEncoder pose_enc(18, 2);
  PoseDecoder pose(pose_enc->num_ch_enc(), 1, 2);
  Checkpoint ckpt;
  add_module_state(ckpt, *model.encoder(), "encoder");
  add_module_state(ckpt, *model.decoder(), "depth");
  add_module_state(ckpt, *pose_enc, "pose_encoder");
  add_module_state(ckpt, *pose, "pose");
  for (const auto& kv : ckpt.tensors) ours.insert(kv.first);
  EXPECT_EQ(python.size(), 120u + 28u + 120u + 8u);
  EXPECT_EQ(ours, python);
}

TEST_F(Monodepth2Import, ConverterNamesAMissingFile) {
  const fs::path broken = dir_ / "broken";
  fs::create_directories(broken);
  fs::copy_file(dir_ / "model" / "encoder.pth", broken / "encoder.pth");
  const int rc =
      run(std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR + "/scripts/import_monodepth2.py " +
              broken.string() + " -o " + (dir_ / "broken.rcvc").string(),
          dir_ / "broken.log");
  EXPECT_EQ(rc, 2);
  const std::string log = read_bytes(dir_ / "broken.log");
  EXPECT_NE(log.find("depth.pth"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(dir_ / "broken.rcvc"));
}
