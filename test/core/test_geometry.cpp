// Geometry with Monodepth2's conventions: disp_to_depth, intrinsics scaling,
// back-projection / projection, axis-angle transforms.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <Eigen/Geometry>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/geometry/pose.h"
#include "support/tensor_support.h"

using namespace rcvc_depth::core;

namespace {

using rcvc_test::max_abs;

// KITTI-like camera at 640x192.
torch::Tensor kitti_K(int64_t batch) { return intrinsics_matrix(371.2, 368.6, 320.0, 96.0, batch); }

}  // namespace

TEST(DispToDepth, EndpointsMapToDepthRange) {
  torch::Tensor disp = torch::tensor({0.0f, 1.0f, 0.5f});
  auto [scaled, depth] = disp_to_depth(disp, 0.1, 100.0);
  EXPECT_NEAR(depth[0].item<double>(), 100.0, 1e-3);
  EXPECT_NEAR(depth[1].item<double>(), 0.1, 1e-6);
  // Middle: 1 / (0.01 + 9.99 * 0.5)
  EXPECT_NEAR(depth[2].item<double>(), 1.0 / (0.01 + 9.99 * 0.5), 1e-6);
  EXPECT_NEAR(max_abs(scaled * depth, torch::ones({3})), 0.0, 1e-6);
}

TEST(DispToDepth, DepthToDispInvertsIt) {
  torch::Tensor disp = torch::rand({2, 1, 8, 8});
  auto depth = disp_to_depth(disp).second;
  EXPECT_LT(max_abs(depth_to_disp(depth), disp), 1e-5);
}

TEST(Intrinsics, ScalingFollowsImageSize) {
  torch::Tensor K = kitti_K(2);
  torch::Tensor half = scale_intrinsics(K, 0.5, 0.25);
  EXPECT_FLOAT_EQ(half[1][0][0].item<float>(), 371.2f * 0.5f);
  EXPECT_FLOAT_EQ(half[1][1][1].item<float>(), 368.6f * 0.25f);
  EXPECT_FLOAT_EQ(half[1][0][2].item<float>(), 160.0f);
  EXPECT_FLOAT_EQ(half[1][1][2].item<float>(), 24.0f);
  EXPECT_FLOAT_EQ(half[0][2][2].item<float>(), 1.0f);
  EXPECT_FLOAT_EQ(half[0][3][3].item<float>(), 1.0f);
  // A 3x3 matrix scales the same way.
  torch::Tensor K3 = K[0].slice(0, 0, 3).slice(1, 0, 3);
  EXPECT_LT(max_abs(scale_intrinsics(K3, 0.5, 0.25), half[0].slice(0, 0, 3).slice(1, 0, 3)), 1e-6);
  EXPECT_THROW(scale_intrinsics(torch::eye(2), 1, 1), std::invalid_argument);
}

TEST(Projection, ProjectOfBackprojectIsIdentity) {
  const int64_t b = 2, h = 24, w = 40;
  torch::Tensor K = scale_intrinsics(kitti_K(b), w / 640.0, h / 192.0);
  torch::Tensor depth = 1.0 + 50.0 * torch::rand({b, 1, h, w});
  torch::Tensor points = backproject_depth(depth, torch::inverse(K));
  ASSERT_EQ(points.sizes(), (std::vector<int64_t>{b, 4, h * w}));
  // The z of each back-projected point is its depth.
  EXPECT_LT(max_abs(points.select(1, 2), depth.view({b, h * w})), 1e-4);
  torch::Tensor identity = torch::eye(4).unsqueeze(0).repeat({b, 1, 1});
  torch::Tensor grid = project_points(points, K, identity, h, w);
  ASSERT_EQ(grid.sizes(), (std::vector<int64_t>{b, h, w, 2}));
  torch::Tensor pix = grid_to_pixels(grid, h, w);
  torch::Tensor u = torch::arange(w, torch::kFloat32).view({1, 1, w}).expand({b, h, w});
  torch::Tensor v = torch::arange(h, torch::kFloat32).view({1, h, 1}).expand({b, h, w});
  EXPECT_LT(max_abs(pix.select(3, 0), u), 1e-3);
  EXPECT_LT(max_abs(pix.select(3, 1), v), 1e-3);
  // Corners land on -1 / +1 (align_corners = true convention).
  EXPECT_NEAR(grid[0][0][0][0].item<double>(), -1.0, 1e-5);
  EXPECT_NEAR(grid[0][h - 1][w - 1][1].item<double>(), 1.0, 1e-5);
}

TEST(Projection, TranslationShiftsPixelsByFocalTimesBaselineOverDepth) {
  const int64_t h = 12, w = 16;
  torch::Tensor K = intrinsics_matrix(20.0, 20.0, 8.0, 6.0);
  torch::Tensor depth = torch::full({1, 1, h, w}, 10.0);
  torch::Tensor points = backproject_depth(depth, torch::inverse(K));
  torch::Tensor T = torch::eye(4).unsqueeze(0);
  T[0][0][3] = 0.5;  // camera points move 0.5 m along +x
  torch::Tensor pix = grid_to_pixels(project_points(points, K, T, h, w), h, w);
  torch::Tensor u = torch::arange(w, torch::kFloat32).view({1, 1, w}).expand({1, h, w});
  // du = f * tx / z = 20 * 0.5 / 10 = 1 pixel
  EXPECT_LT(max_abs(pix.select(3, 0) - u, torch::ones({1, h, w})), 1e-4);
}

TEST(Pose, AxisAngleMatchesRodrigues) {
  torch::Tensor aa = torch::tensor({{0.1f, -0.2f, 0.3f}, {0.0f, 0.0f, 0.0f}});
  torch::Tensor R = rot_from_axisangle(aa);
  const Eigen::Vector3d v(0.1, -0.2, 0.3);
  const Eigen::Matrix3d ref = Eigen::AngleAxisd(v.norm(), v.normalized()).toRotationMatrix();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      EXPECT_NEAR(R[0][i][j].item<double>(), ref(i, j), 1e-6);
      EXPECT_NEAR(R[1][i][j].item<double>(), i == j ? 1.0 : 0.0, 1e-6);
    }
  }
  EXPECT_NEAR(R[0][3][3].item<double>(), 1.0, 1e-7);
}

TEST(Pose, InvertGivesTheInverseTransform) {
  torch::manual_seed(3);
  torch::Tensor aa = 0.2 * torch::randn({4, 1, 3});
  torch::Tensor t = torch::randn({4, 1, 3});
  torch::Tensor M = transformation_from_parameters(aa, t);
  torch::Tensor Minv = transformation_from_parameters(aa, t, true);
  torch::Tensor I = torch::eye(4).unsqueeze(0).expand({4, 4, 4});
  EXPECT_LT(max_abs(torch::matmul(M, Minv), I), 1e-5);
  EXPECT_LT(max_abs(torch::matmul(Minv, M), I), 1e-5);
  EXPECT_LT(max_abs(Minv, torch::inverse(M)), 1e-5);
  // Forward is rotate-then-translate: the translation column equals t.
  EXPECT_LT(max_abs(M.slice(1, 0, 3).select(2, 3), t.view({4, 3})), 1e-6);
}

// rcvc_eval --poses: the errors of hand-built motions. Truth: 1 m forward with a 2 deg yaw,
// then 0.5 m forward with -1 deg; the estimate has no rotation and twice the translation.
TEST(Pose, ErrorsOfHandBuiltMotions) {
  auto motion = [](double yaw_deg, double forward) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() =
        Eigen::AngleAxisd(yaw_deg * M_PI / 180.0, Eigen::Vector3d::UnitY()).toRotationMatrix();
    T.translation() = Eigen::Vector3d(0, 0, forward);
    const Eigen::Matrix4d m = T.matrix();
    return torch::from_blob(const_cast<double*>(m.data()), {4, 4}, torch::kFloat64).t().clone();
  };
  const torch::Tensor truth = torch::stack({motion(2, 1.0), motion(-1, 0.5)});
  const torch::Tensor est = torch::stack({motion(0, 2.0), motion(0, 1.0)});
  const PoseErrors e = pose_errors(est, truth);
  EXPECT_EQ(e.pairs, 2u);
  EXPECT_NEAR(e.rotation_deg, 1.5, 1e-9);           // (2 + 1) / 2
  EXPECT_NEAR(e.constant_rotation_deg, 1.5, 1e-9);  // no rotation is what it guessed
  EXPECT_NEAR(e.translation_m, 0.75, 1e-9);         // (1 + 0.5) / 2
  EXPECT_NEAR(e.t_ratio, 2.0, 1e-9);
  EXPECT_NEAR(e.translation_scaled_m, 0.0, 1e-9);
  EXPECT_NEAR(e.constant_translation_m, 0.25, 1e-9);  // mean 0.75 m forward
  EXPECT_NEAR(e.true_translation_m, 0.75, 1e-9);
  EXPECT_NEAR(pose_errors(truth, truth).rotation_deg, 0.0, 1e-6);
  EXPECT_THROW(pose_errors(est, truth.slice(0, 0, 1)), c10::Error);
}

TEST(Pose, RejectsBadShapes) {
  EXPECT_THROW(rot_from_axisangle(torch::zeros({2, 4})), c10::Error);
  EXPECT_THROW(translation_matrix(torch::zeros({2, 2, 3})), c10::Error);
}
