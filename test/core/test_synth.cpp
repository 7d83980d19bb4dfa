// Synthetic sequences: exact ray-cast depth on known scenes, photometric
// consistency of reprojected static pixels (and not of moving ones), determinism,
// and the KITTI raw layout.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/synth/drive_writer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
using namespace rcvc_depth::core::synth;
using namespace rcvc_depth::core::kitti;
namespace fs = std::filesystem;

namespace {

// A level camera 1.65 m above the world origin looking along world +x.
Eigen::Isometry3d level_camera() { return Sequence::optical_mount(1.65); }

Primitive make_box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half) {
  Primitive p;
  p.centre = centre;
  p.half = half;
  return p;
}

torch::Tensor to_tensor(const cv::Mat& m) {  // HxWxC uint8 or HxW float -> [1, C, H, W] float
  cv::Mat f;
  m.convertTo(f, CV_32F, m.depth() == CV_8U ? 1.0 / 255.0 : 1.0);
  const int c = f.channels();
  return torch::from_blob(f.data, {1, f.rows, f.cols, c}, torch::kFloat32)
      .permute({0, 3, 1, 2})
      .clone();
}

}  // namespace

TEST(SynthRenderer, PlaneAtKnownDistanceHasExactDepth) {
  Scene scene;
  scene.has_ground = false;
  scene.statics.push_back(make_box({11.0, 0.0, 1.65}, {1.0, 80.0, 80.0}));  // face at x = 10
  Renderer r(PinholeIntrinsics::kitti_like(640, 192));
  RenderedFrame f;
  r.render(scene, level_camera(), 0.0, 1.0, &f);
  double worst = 0;
  for (int v = 0; v < f.depth.rows; ++v) {
    for (int u = 0; u < f.depth.cols; ++u) {
      worst = std::max(worst, std::abs(f.depth.at<float>(v, u) - 10.0) / 10.0);
    }
  }
  EXPECT_LE(worst, 1e-4);
  EXPECT_EQ(cv::countNonZero(f.moving), 0);
}

TEST(SynthRenderer, GroundPlaneDepthIsCameraHeightTimesFyOverRow) {
  Scene scene;  // no road path: a flat textured ground at z = 0, sky above
  const PinholeIntrinsics cam = PinholeIntrinsics::kitti_like(640, 192);
  Renderer r(cam);
  RenderedFrame f;
  r.render(scene, level_camera(), 0.0, 1.0, &f);
  double worst = 0;
  int ground = 0, sky = 0;
  for (int v = 0; v < f.depth.rows; ++v) {
    for (int u = 0; u < f.depth.cols; ++u) {
      const float d = f.depth.at<float>(v, u);
      if (v <= cam.cy) {
        EXPECT_EQ(d, 0.0f);  // horizon and above: sky has no value
        ++sky;
      } else {
        worst = std::max(worst, std::abs(d - 1.65 * cam.fy / (v - cam.cy)) / d);
        ++ground;
      }
    }
  }
  EXPECT_EQ(ground, 95 * 640);
  EXPECT_EQ(sky, 97 * 640);
  EXPECT_LE(worst, 1e-4);
}

TEST(SynthRenderer, BoxFrontFaceAndSilhouetteAreExact) {
  Scene scene;
  scene.statics.push_back(make_box({21.0, 0.5, 1.0}, {1.0, 1.5, 1.0}));  // x in [20, 22]
  const PinholeIntrinsics cam = PinholeIntrinsics::kitti_like(640, 192);
  Renderer r(cam);
  RenderedFrame f;
  r.render(scene, level_camera(), 0.0, 1.0, &f);
  int face = 0, off = 0;
  double worst = 0;
  for (int v = 0; v < cam.height; ++v) {
    for (int u = 0; u < cam.width; ++u) {
      // Where the pixel's ray meets the plane x = 20 (depth 20 in this camera).
      const double y = -(u - cam.cx) / cam.fx * 20.0, z = 1.65 - (v - cam.cy) / cam.fy * 20.0;
      const bool inside = y > -1.0 + 1e-3 && y < 2.0 - 1e-3 && z > 1e-3 && z < 2.0 - 1e-3;
      const bool outside = y < -1.05 || y > 2.05 || z > 2.05;
      const double d = f.depth.at<float>(v, u);
      if (inside) {
        worst = std::max(worst, std::abs(d - 20.0) / 20.0);
        ++face;
      } else if (outside && v > cam.cy) {
        EXPECT_NEAR(d, 1.65 * cam.fy / (v - cam.cy), 1e-3 * d);  // ground behind the box
        ++off;
      }
    }
  }
  EXPECT_GT(face, 500);
  EXPECT_GT(off, 10000);
  EXPECT_LE(worst, 1e-4);
}

class SynthSequence : public ::testing::Test {
 protected:
  static SequenceConfig config(uint64_t seed, bool drift) {
    SequenceConfig c;
    c.seed = seed;
    c.frames = 40;
    c.exposure_drift = drift;
    return c;
  }
};

TEST_F(SynthSequence, CameraRidesAt1p65MetresBetween5And15MetresPerSecond) {
  const Sequence seq(config(2, true));
  ASSERT_EQ(seq.size(), 40);
  for (int i = 0; i < seq.size(); ++i) {
    EXPECT_GE(seq.speed(i), 5.0 - 1e-9);
    EXPECT_LE(seq.speed(i), 15.0 + 1e-9);
    EXPECT_NEAR(seq.camera_pose(i).translation().z(), 1.65, 0.02);
    EXPECT_NEAR(seq.time(i), i * 0.1, 1e-12);
  }
  const double travelled =
      (seq.base_pose(39).translation() - seq.base_pose(0).translation()).norm();
  EXPECT_GT(travelled, 3.9 * 5.0 * 0.9);
  EXPECT_LT(travelled, 3.9 * 15.0);
}

// Warps frame t into frame t+1 with the true depth of t+1 and the true relative
// pose (Monodepth2's backproject / project / grid_sample) and compares with t+1.
TEST_F(SynthSequence, TrueDepthAndPoseReprojectStaticPixelsButNotMovingOnes) {
  const Sequence seq(config(5, false));
  Renderer r(seq.camera());
  const PinholeIntrinsics& c = seq.camera();
  torch::Tensor K = intrinsics_matrix(c.fx, c.fy, c.cx, c.cy);
  double static_sum = 0, moving_sum = 0;
  int64_t static_n = 0, moving_n = 0;
  RenderedFrame a, b;
  for (int t = 0; t + 1 < seq.size(); t += 3) {
    seq.render(t, &r, &a);
    seq.render(t + 1, &r, &b);
    const Eigen::Matrix4d rel = (seq.camera_pose(t).inverse() * seq.camera_pose(t + 1)).matrix();
    torch::Tensor T = torch::from_blob(const_cast<double*>(rel.data()), {1, 4, 4}, torch::kFloat64)
                          .transpose(1, 2)  // Eigen is column-major
                          .to(torch::kFloat32);
    torch::Tensor depth = to_tensor(b.depth);
    torch::Tensor grid =
        project_points(backproject_depth(depth, torch::inverse(K)), K, T, c.height, c.width);
    torch::Tensor warped =
        torch::grid_sampler(to_tensor(a.rgb), grid, 0, 1, true);    // bilinear, border
    torch::Tensor err = (warped - to_tensor(b.rgb)).abs().mean(1);  // [1, H, W]
    torch::Tensor inside = (grid.abs() < 0.98).all(3) & (depth.squeeze(1) > 0);
    torch::Tensor moving = to_tensor(b.moving).squeeze(1) > 0.5;
    torch::Tensor stat = inside & moving.logical_not();
    torch::Tensor mov = inside & moving;
    static_sum += err.masked_select(stat).sum().item<double>();
    static_n += stat.sum().item<int64_t>();
    moving_sum += err.masked_select(mov).sum().item<double>();
    moving_n += mov.sum().item<int64_t>();
  }
  ASSERT_GT(static_n, 100000);
  ASSERT_GT(moving_n, 1000) << "the test sequence must show moving cars";
  const double static_err = static_sum / static_n, moving_err = moving_sum / moving_n;
  std::printf(
      "mean abs reprojection error (0..1): static %.4f over %ld px, moving %.4f over %ld px\n",
      static_err, static_n, moving_err, moving_n);
  EXPECT_LT(static_err, 0.02);
  EXPECT_GT(moving_err, 3.0 * static_err);
}

TEST_F(SynthSequence, SameSeedGivesIdenticalBytes) {
  const Sequence s1(config(9, true)), s2(config(9, true)), s3(config(10, true));
  Renderer r(s1.camera());
  RenderedFrame a, b, c;
  s1.render(17, &r, &a);
  s2.render(17, &r, &b);
  s3.render(17, &r, &c);
  EXPECT_EQ(cv::norm(a.rgb, b.rgb, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(a.depth, b.depth, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(a.rgb, c.rgb, cv::NORM_L1), 1e5);  // another seed, another town
}

TEST_F(SynthSequence, KittiLayoutRoundTripsAndIsByteIdentical) {
  const fs::path root = fs::temp_directory_path() / ("rcvc_synth_" + std::to_string(::getpid()));
  fs::remove_all(root);
  SequenceConfig cfg = config(4, true);
  cfg.frames = 6;
  const Sequence seq(cfg);
  std::vector<DriveRecord> records;
  for (const char* sub : {"a", "b"}) {
    Renderer r(seq.camera());
    KittiDriveWriter w((root / sub).string(), "2026_01_01", 3, seq.camera());
    RenderedFrame f;
    for (int i = 0; i < seq.size(); ++i) {
      seq.render(i, &r, &f);
      w.add(i, seq.time(i), seq.camera_pose(i), f);
    }
    records.push_back(w.finish());
    write_splits((root / sub).string(), "synthetic", {records.back()}, {records.back()});
  }
  EXPECT_EQ(records[0].folder, "2026_01_01/2026_01_01_drive_0003_sync");
  // Same seed, same bytes, file by file.
  int files = 0;
  for (const auto& e : fs::recursive_directory_iterator(root / "a")) {
    if (!e.is_regular_file()) continue;
    ++files;
    const fs::path twin = root / "b" / fs::relative(e.path(), root / "a");
    EXPECT_EQ(rcvc_test::read_bytes(e.path()), rcvc_test::read_bytes(twin)) << e.path();
  }
  EXPECT_EQ(files, 6 * 3 + 3 + 2);  // images, depth, masks; stamps, poses, calib; 2 splits

  const fs::path drive = root / "a" / records[0].folder;
  Renderer r(seq.camera());
  RenderedFrame f;
  seq.render(2, &r, &f);
  const cv::Mat png = cv::imread(
      (drive / "proj_depth/groundtruth/image_02/0000000002.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(png.type(), CV_16UC1);
  const cv::Mat back = kitti_png_to_depth(png);
  double worst = 0;
  int valid = 0;
  for (int v = 0; v < f.depth.rows; ++v) {
    for (int u = 0; u < f.depth.cols; ++u) {
      const float d = f.depth.at<float>(v, u);
      if (d <= 0) {
        EXPECT_EQ(png.at<uint16_t>(v, u), 0);  // sky: no value
      } else if (d < 255.0f) {
        worst = std::max(worst, double(std::abs(back.at<float>(v, u) - d)));
        ++valid;
      }
    }
  }
  EXPECT_GT(valid, 0.5 * f.depth.total());
  EXPECT_LE(worst, 0.5 / 256 + 1e-6);
  const cv::Mat rgb =
      cv::imread((drive / "image_02/data/0000000002.png").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(rgb.empty());
  EXPECT_EQ(rgb.at<cv::Vec3b>(50, 60)[0], f.rgb.at<cv::Vec3b>(50, 60)[2]);  // stored as BGR

  // Calibration and poses parse back to what was rendered.
  const std::vector<double> p =
      rcvc_test::calib_row(root / "a" / "2026_01_01" / "calib_cam_to_cam.txt", "P_rect_02:");
  ASSERT_EQ(p.size(), 12u);
  EXPECT_NEAR(p[0], 0.58 * 640, 1e-6);
  EXPECT_NEAR(p[5], 1.92 * 192, 1e-6);
  EXPECT_NEAR(p[2], 320, 1e-6);
  std::string line;
  std::istringstream poses(rcvc_test::read_bytes(drive / "poses.txt"));
  int n = 0;
  while (std::getline(poses, line)) {
    std::istringstream is(line);
    const Eigen::Matrix4d M = seq.camera_pose(n).matrix();
    for (int k = 0; k < 12; ++k) {
      double x;
      is >> x;
      EXPECT_NEAR(x, M(k / 4, k % 4), 1e-6);
    }
    ++n;
  }
  EXPECT_EQ(n, 6);
  // Each test line's tag from its own motion mask, by the 0.5 % rule.
  std::istringstream split(rcvc_test::read_bytes(root / "a" / "splits/synthetic/test_files.txt"));
  int lines = 0;
  while (std::getline(split, line)) {
    std::istringstream is(line);
    std::string folder, side, tag;
    int index = -1;
    is >> folder >> index >> side >> tag;
    const cv::Mat mask = cv::imread(
        (drive / "motion_mask/image_02" / kitti_frame_name(index)).string(), cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(mask.empty()) << line;
    const double share = cv::countNonZero(mask) / double(mask.total());
    EXPECT_EQ(tag, share >= 0.005 ? "motion" : "static") << line << " (moving share " << share << ")";
    ++lines;
  }
  EXPECT_EQ(lines, 2);  // frames 1 and 3 of 6 (stride 2, first and last left out)
  fs::remove_all(root);
}

// The motion / static tag by value: frames whose masks show 0.4 %, 0.5 % and 0.6 % moving
// pixels are tagged static, motion, motion.
TEST(KittiDriveWriter, TagsAFrameMotionFromHalfAPercentOfMovingPixels) {
  const fs::path root = rcvc_test::fresh_dir("rcvc_motion_tag");
  const PinholeIntrinsics k = PinholeIntrinsics::kitti_like(100, 40);  // 4000 pixels
  KittiDriveWriter w(root.string(), "2026_01_01", 1, k);
  const std::vector<int> moving = {0, 16, 20, 24, 0};  // 0 %, 0.4 %, 0.5 %, 0.6 %, 0 %
  for (int i = 0; i < int(moving.size()); ++i) {
    RenderedFrame f;
    f.rgb = cv::Mat(k.height, k.width, CV_8UC3, cv::Scalar::all(90));
    f.depth = cv::Mat(k.height, k.width, CV_32FC1, cv::Scalar(10.0f));
    f.moving = cv::Mat(k.height, k.width, CV_8UC1, cv::Scalar(0));
    for (int p = 0; p < moving[size_t(i)]; ++p) f.moving.at<uint8_t>(p % k.height, p / k.height) = 255;
    w.add(i, 0.1 * i, Eigen::Isometry3d::Identity(), f);
  }
  const DriveRecord r = w.finish();
  write_splits(root.string(), "t", {}, {r}, 1);
  EXPECT_EQ(rcvc_test::read_bytes(root / "splits/t/test_files.txt"),
            "2026_01_01/2026_01_01_drive_0001_sync 1 l static\n"
            "2026_01_01/2026_01_01_drive_0001_sync 2 l motion\n"
            "2026_01_01/2026_01_01_drive_0001_sync 3 l motion\n");
  fs::remove_all(root);
}
