// Uses rcvc_depth_core (LibTorch model, OpenCV image) and rcvc_depth_cloud (PCL ground fit)
// through their installed headers: loads a model, runs it on a synthetic road image, prints
// what a downstream user would read.
#include <rcvc_depth/core/geometry/camera_height_scale.h>
#include <rcvc_depth/core/infer/depth_model.h>

#include <cstdio>
#include <opencv2/core.hpp>

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: downstream MODEL.rcvc\n");
    return 2;
  }
  rcvc_depth::core::DepthModel model = rcvc_depth::core::DepthModel::load(argv[1]);
  const rcvc_depth::core::ModelCard& card = model.card();
  cv::Mat image(card.height, card.width, CV_8UC3, cv::Scalar(90, 110, 130));
  const torch::Tensor depth =
      model.infer(image, rcvc_depth::core::ColorOrder::kRGB).depth.squeeze();
  // A flat road 1.5 m below the camera, through the PCL plane fit of rcvc_depth_cloud.
  rcvc_depth::core::PinholeIntrinsics K;
  K.width = 64;
  K.height = 48;
  K.fx = K.fy = 50;
  K.cx = 31.5;
  K.cy = 23.5;
  cv::Mat road(K.height, K.width, CV_32FC1, cv::Scalar(0.0f));
  for (int v = K.height / 2 + 2; v < K.height; ++v)
    road.row(v).setTo(static_cast<float>(1.5 * K.fy / (v - K.cy)));
  const rcvc_depth::core::GroundFit fit = rcvc_depth::core::fit_ground_plane(road, K, {});
  std::printf("downstream: model %dx%d %s, depth %lld x %lld, ground fit %s height %.4f\n",
              card.width, card.height, card.metric ? "metric" : "relative",
              static_cast<long long>(depth.size(0)), static_cast<long long>(depth.size(1)),
              fit.valid ? "valid" : fit.reason.c_str(), fit.height);
  return 0;
}
