// The adaptation's window builder (core, no ROS), which the adaptation nodelet's camera
// callback and rcvc_adapt's loop both feed: which frames it accepts (stride_frames,
// stride_metres), where it restarts (a stamp not after the last accepted one, a size
// change), and that a frame shared by successive windows is prepared once. The expected
// frames are written out by hand here (those of the nodelet's rostests where they meet).
#include <gtest/gtest.h>

#include <filesystem>
#include <map>
#include <tuple>
#include <vector>

#include "rcvc_depth/core/adapt/window_builder.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"
#include "support/loss_terms_support.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

namespace {

using Triple = std::array<long, 3>;

// A frame already prepared (a placeholder tensor): the selection needs no model.
StreamFrame prepared_frame(double stamp, int width = 64, int height = 32,
                           std::optional<double> z = std::nullopt) {
  StreamFrame f;
  f.stamp = stamp;
  f.width = width;
  f.height = height;
  AdaptFrame a;
  a.image = torch::zeros({1, 3, 4, 4});
  a.K = torch::eye(4).unsqueeze(0);
  f.prepared = a;
  if (z) {
    const double zz = *z;
    f.pose = [zz] { return std::optional(Eigen::Isometry3d(Eigen::Translation3d(0, 0, zz))); };
  }
  return f;
}

// The frames (numbers in the order offered) of every window the builder returned.
struct Fed {
  std::vector<long> accepted;
  std::vector<Triple> windows;
  std::vector<long> restarted;
};

Fed feed(WindowBuilder& b, std::vector<StreamFrame> frames) {
  Fed out;
  for (size_t i = 0; i < frames.size(); ++i) {
    const WindowBuilder::Added a = b.add(std::move(frames[i]));
    if (a.restarted) out.restarted.push_back(long(i));
    if (a.accepted) out.accepted.push_back(long(i));
    EXPECT_EQ(a.accepted, b.ring().size() > 0 && b.ring().back()->index() == long(i));
    if (a.window) {
      const AdaptWindow& w = *a.window;
      out.windows.push_back({w[0].index(), w[1].index(), w[2].index()});
      EXPECT_EQ(w.index, long(out.windows.size()) - 1);
    }
  }
  return out;
}

// A tiny DepthNet (96 x 64, its weights shaken) for the adapter; PoseNet and OffsetNet
// start from their random weights, which is all the preparation and the comparison need.
fs::path tiny_model() {
  static const fs::path path = [] {
    const fs::path dir = rcvc_test::fresh_dir("window_builder");
    ModelCard card;
    card.width = 96;
    card.height = 64;
    card.trained_on = "test_window_builder";
    torch::manual_seed(5);
    DepthModel m(card);
    {
      torch::NoGradGuard ng;
      for (auto& p : m.decoder()->parameters()) p.add_(0.05 * torch::randn_like(p));
    }
    m.save((dir / "tiny.rcvc").string());
    return dir / "tiny.rcvc";
  }();
  return path;
}

// A synthetic drive's frames at 96 x 64 (the camera's own size).
struct Drive {
  synth::Sequence seq;
  std::vector<cv::Mat> images;
  explicit Drive(int n)
      : seq([n] {
          synth::SequenceConfig c;
          c.width = 96;
          c.height = 64;
          c.frames = n;
          c.seed = 7;
          return c;
        }()) {
    synth::Renderer r(seq.camera());
    synth::RenderedFrame f;
    for (int i = 0; i < n; ++i) {
      seq.render(i, &r, &f);
      images.push_back(f.rgb.clone());
    }
  }
  StreamFrame frame(int i) const {
    StreamFrame f;
    f.image = images.at(i);
    f.order = ColorOrder::kRGB;
    f.width = f.image.cols;
    f.height = f.image.rows;
    const auto& c = seq.camera();
    f.fx = c.fx;
    f.fy = c.fy;
    f.cx = c.cx;
    f.cy = c.cy;
    f.stamp = 0.1 * i;
    f.source = i;
    return f;
  }
};

}  // namespace

// stride_frames 2 over frames 0..8: exactly 0, 2, 4, 6, 8 accepted and windows (0,2,4),
// (2,4,6), (4,6,8) (the nodelet's AdaptationFeatures.StrideFramesErrorImageWarnThreshold);
// stride 3 over 0..9: 0, 3, 6, 9 and (0,3,6), (3,6,9); stride 1: every frame.
TEST(WindowBuilder, StrideFramesAcceptsEveryNthFrame) {
  for (const auto& [stride, n, accepted, windows] :
       std::vector<std::tuple<int, int, std::vector<long>, std::vector<Triple>>>{
           {2, 9, {0, 2, 4, 6, 8}, {{0, 2, 4}, {2, 4, 6}, {4, 6, 8}}},
           {3, 10, {0, 3, 6, 9}, {{0, 3, 6}, {3, 6, 9}}},
           {1, 5, {0, 1, 2, 3, 4}, {{0, 1, 2}, {1, 2, 3}, {2, 3, 4}}},
           {0, 4, {0, 1, 2, 3}, {{0, 1, 2}, {1, 2, 3}}}}) {  // < 1 counts as 1
    WindowBuilder b({stride, 0.0});
    std::vector<StreamFrame> frames;
    for (int i = 0; i < n; ++i) frames.push_back(prepared_frame(i));
    const Fed fed = feed(b, std::move(frames));
    EXPECT_EQ(fed.accepted, accepted) << "stride " << stride;
    EXPECT_EQ(fed.windows, windows) << "stride " << stride;
    EXPECT_TRUE(fed.restarted.empty());
    const WindowBuilder::Counters c = b.counters();
    EXPECT_EQ(c.offered, n);
    EXPECT_EQ(c.accepted, long(accepted.size()));
    EXPECT_EQ(c.windows, long(windows.size()));
    EXPECT_EQ(c.stamp_restarts + c.size_restarts, 0);
  }
}

// stride_metres 0.5, positions (z, metres) 0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8, none, 2.5,
// 3.1, 3.2, 3.8: frames 0, 2, 4, 6, 7 (no position: accepted), 8, 9, 11 and windows
// (0,2,4), (2,4,6), (4,6,7), (6,7,8), (7,8,9), (8,9,11), as the nodelet's
// AdaptationFeatures.StrideMetresAndFramesWithoutTf. With stride_frames 2 as well over
// z = 0.2 i (i = 0..9): the position is asked only of frames 0, 2, 3, 5, 6, 8, 9 (the
// others fail the frame count first), 0, 3, 6, 9 accepted, windows (0,3,6), (3,6,9).
TEST(WindowBuilder, StrideMetresWaitsForTheTravel) {
  {
    WindowBuilder b({1, 0.5});
    const std::vector<std::optional<double>> z = {0,   0.2,          0.6, 0.7, 1.2, 1.3,
                                                  1.8, std::nullopt, 2.5, 3.1, 3.2, 3.8};
    std::vector<StreamFrame> frames;
    for (size_t i = 0; i < z.size(); ++i) frames.push_back(prepared_frame(i, 64, 32, z[i]));
    const Fed fed = feed(b, std::move(frames));
    EXPECT_EQ(fed.accepted, (std::vector<long>{0, 2, 4, 6, 7, 8, 9, 11}));
    EXPECT_EQ(fed.windows, (std::vector<Triple>{
                               {0, 2, 4}, {2, 4, 6}, {4, 6, 7}, {6, 7, 8}, {7, 8, 9}, {8, 9, 11}}));
    ASSERT_EQ(b.ring().size(), 3u);  // 8, 9, 11
    EXPECT_DOUBLE_EQ(b.ring().back()->pose()->translation().z(), 3.8);
  }
  {
    WindowBuilder b({2, 0.5});
    std::vector<long> asked;
    std::vector<StreamFrame> frames;
    for (int i = 0; i < 10; ++i) {
      StreamFrame f = prepared_frame(i);
      f.pose = [&asked, i] {
        asked.push_back(i);
        return std::optional(Eigen::Isometry3d(Eigen::Translation3d(0, 0, 0.2 * i)));
      };
      frames.push_back(std::move(f));
    }
    const Fed fed = feed(b, std::move(frames));
    EXPECT_EQ(asked, (std::vector<long>{0, 2, 3, 5, 6, 8, 9}));
    EXPECT_EQ(fed.accepted, (std::vector<long>{0, 3, 6, 9}));
    EXPECT_EQ(fed.windows, (std::vector<Triple>{{0, 3, 6}, {3, 6, 9}}));
  }
  {  // A prepared frame's own camera_pose is its position when no lookup is given.
    WindowBuilder b({1, 0.5});
    std::vector<StreamFrame> frames;
    for (int i = 0; i < 5; ++i) {
      StreamFrame f = prepared_frame(i);
      f.prepared->camera_pose = Eigen::Isometry3d(Eigen::Translation3d(0.3 * i, 0, 0));
      frames.push_back(std::move(f));
    }
    EXPECT_EQ(feed(b, std::move(frames)).accepted, (std::vector<long>{0, 2, 4}));
  }
}

// Restarts, stride 1, sizes A = 64 x 32 and B = 80 x 32. Frames (number: stamp size):
// 0: 0 A, 1: 1 A, 2: 2 A, 3: 3 A, 4: 2.5 A (back), 5: 3.5 A, 6: 4.5 A, 7: 5.5 B (size),
// 8: 6.5 B, 9: 7.5 B, 10: 7.5 B (repeated), 11: 8.5 B, 12: 9.5 B. Windows (0,1,2),
// (1,2,3), (4,5,6), (7,8,9), (10,11,12): none across a restart; restarts at 4, 7, 10
// (2 by stamp, 1 by size). With stride 2 the frame after a restart is accepted at once.
TEST(WindowBuilder, AStampGoingBackOrASizeChangeRestarts) {
  WindowBuilder b({1, 0.0});
  const std::vector<std::pair<double, int>> s = {
      {0, 64},   {1, 64},   {2, 64},   {3, 64},   {2.5, 64}, {3.5, 64}, {4.5, 64},
      {5.5, 80}, {6.5, 80}, {7.5, 80}, {7.5, 80}, {8.5, 80}, {9.5, 80}};
  std::vector<StreamFrame> frames;
  for (const auto& [stamp, w] : s) frames.push_back(prepared_frame(stamp, w, 32));
  const Fed fed = feed(b, std::move(frames));
  EXPECT_EQ(fed.windows,
            (std::vector<Triple>{{0, 1, 2}, {1, 2, 3}, {4, 5, 6}, {7, 8, 9}, {10, 11, 12}}));
  EXPECT_EQ(fed.restarted, (std::vector<long>{4, 7, 10}));
  EXPECT_EQ(fed.accepted.size(), 13u);
  const WindowBuilder::Counters c = b.counters();
  EXPECT_EQ(c.stamp_restarts, 2);
  EXPECT_EQ(c.size_restarts, 1);
  EXPECT_EQ(c.windows, 5);

  WindowBuilder b2({2, 0.0});
  std::vector<StreamFrame> f2;
  for (double t : {0.0, 1.0, 2.0, 1.5, 1.6, 2.5, 3.0, 3.5}) f2.push_back(prepared_frame(t));
  const Fed fed2 = feed(b2, std::move(f2));
  EXPECT_EQ(fed2.accepted, (std::vector<long>{0, 2, 3, 5, 7}));
  EXPECT_EQ(fed2.windows, (std::vector<Triple>{{3, 5, 7}}));
  EXPECT_EQ(fed2.restarted, (std::vector<long>{3}));
}

// Seven frames of a drive, stride 1: 5 windows, and 7 preparations (one per accepted
// frame), not 15: after window k (0-based) k + 3 frames are prepared; a window's frames
// t and t+1 are the next window's t-1 and t, the same tensors. Each window's terms are
// those of the frames prepared three times per window, as the nodelet and rcvc_adapt did
// before the builder (to 1e-6 of the value: the same numbers in another order of memo
// hits), and the prepared frames equal adapter.prepare on the same image exactly.
TEST(WindowBuilder, SharedFramesArePreparedOnceAndGiveTheSameTerms) {
  configure_threads(2);
  const rcvc_test::OneConvKernel one_kernel;
  const Drive drive(7);
  AdaptationConfig ac;
  ac.model_path = tiny_model().string();
  ac.use_given_poses = false;
  OnlineAdapter adapter(ac), reference(ac);
  WindowBuilder b;
  std::optional<AdaptWindow> last;
  int k = 0;
  for (int i = 0; i < 7; ++i) {
    const WindowBuilder::Added a = b.add(drive.frame(i));
    ASSERT_TRUE(a.accepted);
    if (i == 0) {
      EXPECT_EQ(b.counters().preparations, 0) << "prepared when a window needs it";
    }
    if (!a.window) continue;
    const AdaptWindow& w = *a.window;
    const double total = process_window(adapter, w).terms.total.item<double>();
    EXPECT_EQ(b.counters().preparations, k + 3) << "window " << k;
    for (int j = 0; j < 3; ++j) EXPECT_TRUE(w[j].is_prepared());
    if (last) {
      EXPECT_TRUE(w[0].prepared(adapter).image.is_same((*last)[1].prepared(adapter).image));
      EXPECT_TRUE(w[1].prepared(adapter).image.is_same((*last)[2].prepared(adapter).image));
      EXPECT_EQ(&w[1], &(*last)[2]);
    }
    auto old_way = [&](int f) {
      const StreamFrame s = drive.frame(f);
      return reference.prepare(s.image, s.order, s.fx, s.fy, s.cx, s.cy, s.stamp);
    };
    const AdaptFrame p = old_way(i - 1);
    EXPECT_TRUE(torch::equal(p.image, w[1].prepared(adapter).image));
    EXPECT_TRUE(torch::equal(p.K, w[1].prepared(adapter).K));
    EXPECT_DOUBLE_EQ(w[1].prepared(adapter).stamp, 0.1 * (i - 1));
    const double want = reference.process(old_way(i - 2), p, old_way(i)).terms.total.item<double>();
    EXPECT_NEAR(total, want, 1e-6 * std::fabs(want)) << "window " << k;
    EXPECT_EQ(std::any_cast<int>(w[1].source()), i - 1);
    last = w;
    ++k;
  }
  EXPECT_EQ(k, 5);
  const WindowBuilder::Counters c = b.counters();
  EXPECT_EQ(c.accepted, 7);
  EXPECT_EQ(c.windows, 5);
  EXPECT_EQ(c.preparations, 7);
  fs::remove_all(tiny_model().parent_path());
}

// rcvc_adapt's feed (stamps 0.1 i, each pass from the drive's first frame again,
// positions from the drive's poses) and the nodelet's (the same frames from a looped bag:
// ROS stamps 1.7e9 s + 0.1 i as seconds, positions from TF looked up per frame) through
// the builder give the same windows on the same frames: stride 2 over frames 0..8 twice
// (the second pass restarts by its stamps): (0,2,4), (2,4,6), (4,6,8) per pass;
// stride_metres 0.5 over z = 0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8: (0,2,4), (2,4,6) (the
// nodelet's AdaptationFeatures.StrideMetresWithoutTfPoses).
TEST(WindowBuilder, RcvcAdaptsWindowsOnADriveEqualTheNodelets) {
  auto drive_windows = [](WindowBuilderConfig cfg, int n, int passes, const std::vector<double>& z,
                          bool nodelet) {
    WindowBuilder b(cfg);
    std::vector<Triple> out;
    const double clock = 1.7e9;
    for (int pass = 0; pass < passes; ++pass) {
      for (int i = 0; i < n; ++i) {
        StreamFrame f = prepared_frame(nodelet ? clock + 0.1 * i : 0.1 * i, 96, 64);
        f.prepared = std::nullopt;
        f.image = cv::Mat(64, 96, CV_8UC3, cv::Scalar(i, i, i));
        f.source = i;
        if (!z.empty()) {
          const double zz = z.at(i);
          f.pose = [zz] {
            return std::optional(Eigen::Isometry3d(Eigen::Translation3d(0, 0, zz)));
          };
        }
        const WindowBuilder::Added a = b.add(std::move(f));
        if (a.window) {
          const AdaptWindow& w = *a.window;
          out.push_back({std::any_cast<int>(w[0].source()), std::any_cast<int>(w[1].source()),
                         std::any_cast<int>(w[2].source())});
        }
      }
    }
    return out;
  };
  const std::vector<Triple> two = {{0, 2, 4}, {2, 4, 6}, {4, 6, 8}};
  std::vector<Triple> twice = two;
  twice.insert(twice.end(), two.begin(), two.end());
  EXPECT_EQ(drive_windows({2, 0.0}, 9, 2, {}, false), twice);
  EXPECT_EQ(drive_windows({2, 0.0}, 9, 2, {}, true), twice);
  EXPECT_EQ(drive_windows({2, 0.0}, 9, 1, {}, true), two);
  const std::vector<double> z = {0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8};
  const std::vector<Triple> metres = {{0, 2, 4}, {2, 4, 6}};
  EXPECT_EQ(drive_windows({1, 0.5}, 7, 1, z, false), metres);
  EXPECT_EQ(drive_windows({1, 0.5}, 7, 1, z, true), metres);
}
