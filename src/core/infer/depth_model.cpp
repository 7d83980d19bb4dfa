#include "rcvc_depth/core/infer/depth_model.h"

#include <array>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/infer/area_resize.h"
#include "rcvc_depth/core/infer/pil_resize.h"
#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

namespace F = torch::nn::functional;

namespace {

torch::Tensor resize_bilinear(const torch::Tensor& x, int64_t h, int64_t w) {
  if (x.size(2) == h && x.size(3) == w) return x;
  return F::interpolate(x, F::InterpolateFuncOptions()
                               .size(std::vector<int64_t>{h, w})
                               .mode(torch::kBilinear)
                               .align_corners(false));
}

// torchvision's ToTensor of an 8-bit value v: float32(v) / 255 (the same torch division).
const float* to_tensor_values() {
  static const std::vector<float> lut = [] {
    const torch::Tensor t = torch::arange(256, torch::kUInt8).to(torch::kFloat32).div(255);
    return std::vector<float>(t.data_ptr<float>(), t.data_ptr<float>() + 256);
  }();
  return lut.data();
}

// Monodepth2's test_simple on an 8-bit image: RGB, Pillow's LANCZOS to width x height,
// ToTensor. The resize runs per channel, so it runs before the reorder (and on grey before
// the replication), which does not change a byte.
torch::Tensor monodepth2_input(const cv::Mat& image, ColorOrder order, int64_t width,
                               int64_t height) {
  if (image.depth() != CV_8U) {
    throw std::invalid_argument(
        "DepthModel: Resize::kMonodepth2 (--preprocess monodepth2: Pillow's LANCZOS resize of "
        "8-bit RGB, as Monodepth2's test_simple) needs an 8-bit image, got " +
        cv::typeToString(image.type()) +
        "; convert it to 8 bits or use Resize::kDefault (--preprocess default)");
  }
  const bool bgr = order == ColorOrder::kBGR;
  cv::Mat src = image;
  if (image.channels() == 4)
    cv::cvtColor(image, src, bgr ? cv::COLOR_BGRA2BGR : cv::COLOR_RGBA2RGB);
  const cv::Mat small = pil_resize_lanczos(src, cv::Size(int(width), int(height)));
  torch::Tensor t = torch::empty({1, 3, height, width}, torch::kFloat32);
  const float* lut = to_tensor_values();
  float* r = t.data_ptr<float>();
  float* g = r + height * width;
  float* b = g + height * width;
  const int c = small.channels();
  const int ri = c == 1 ? 0 : (bgr ? 2 : 0), bi = c == 1 ? 0 : (bgr ? 0 : 2), gi = c == 1 ? 0 : 1;
  for (int y = 0; y < small.rows; ++y) {
    const uint8_t* p = small.ptr<uint8_t>(y);
    const int64_t o = int64_t(y) * width;
    for (int x = 0; x < small.cols; ++x, p += c) {
      r[o + x] = lut[p[ri]];
      g[o + x] = lut[p[gi]];
      b[o + x] = lut[p[bi]];
    }
  }
  return t;
}

}  // namespace

Resize parse_resize(const std::string& name) {
  if (name == "default") return Resize::kDefault;
  if (name == "monodepth2") return Resize::kMonodepth2;
  throw std::invalid_argument("'" + name + "' is not a preprocessing (default, monodepth2)");
}

const char* resize_name(Resize mode) {
  return mode == Resize::kMonodepth2 ? "monodepth2" : "default";
}

torch::Device parse_device(const std::string& name, std::string* note) {
  torch::Device device(torch::kCPU);
  try {
    device = torch::Device(name);
  } catch (const std::exception&) {
    throw std::invalid_argument("'" + name + "' is not a torch device (cpu, cuda, cuda:0, ...)");
  }
  if (device.is_cuda() && !torch::cuda::is_available()) {
    if (note) *note = "device '" + name + "' requested but CUDA is not available: running on cpu";
    return torch::Device(torch::kCPU);
  }
  return device;
}

DepthModel::DepthModel(const ModelCard& card, torch::Device device) : card_(card), device_(device) {
  card_.validate("model card");
  encoder_ = ResnetEncoder(card_.num_layers, 1);
  decoder_ = DepthDecoder(encoder_->num_ch_enc());
  to(device_);
}

DepthModel DepthModel::load(const std::string& path, torch::Device device) {
  Checkpoint ckpt = Checkpoint::load(path);
  DepthModel model(ckpt.card, torch::kCPU);
  load_module_state(*model.encoder_, ckpt, "encoder");
  load_module_state(*model.decoder_, ckpt, "depth");
  model.to(device);
  model.eval();
  model.fold_batch_norm();
  return model;
}

void DepthModel::save(const std::string& path, bool fp16) const {
  Checkpoint ckpt;
  ckpt.card = card_;
  add_module_state(ckpt, *encoder_, "encoder");
  add_module_state(ckpt, *decoder_, "depth");
  ckpt.save(path, fp16);
}

DepthDecoderOutput DepthModel::forward(const torch::Tensor& images) {
  // A model never folded (a Trainer's, evaluated between optimiser steps) takes the fast
  // path too while oneDNN inference is on; the encoder and decoder take their inference
  // weights themselves, and again after every change of the weights.
  if (fast_inference_ && (folded_ || switches().onednn_inference) &&
      !torch::GradMode::is_enabled() && !encoder_->is_training() && !decoder_->is_training()) {
    return decoder_->forward_inference(encoder_->forward_inference(images));
  }
  return decoder_->forward(encoder_->forward(images));
}

torch::Tensor DepthModel::depth_from_disp(const torch::Tensor& disp) const {
  return card_.depth_scale * disp_to_depth(disp, card_.min_depth, card_.max_depth).second;
}

DepthOutput DepthModel::infer(const torch::Tensor& images, bool resize_to_input) {
  TORCH_CHECK(images.dim() == 4 && images.size(1) == 3,
              "DepthModel::infer: images must be [B,3,H,W], got ", images.sizes());
  c10::InferenceMode guard;
  const int64_t in_h = images.size(2), in_w = images.size(3);
  torch::Tensor x = resize_bilinear(images.to(device_, torch::kFloat32), card_.height, card_.width);
  DepthOutput out;
  out.disp = forward(x).disp[0];
  if (resize_to_input) out.disp = resize_bilinear(out.disp, in_h, in_w);
  out.depth = depth_from_disp(out.disp);
  return out;
}

torch::Tensor DepthModel::preprocess(const cv::Mat& image, ColorOrder order) const {
  if (image.empty()) throw std::invalid_argument("DepthModel: empty image");
  const int ch = image.channels();
  if (ch != 1 && ch != 3 && ch != 4)
    throw std::invalid_argument("DepthModel: unsupported channel count " + std::to_string(ch));
  double scale = 1.0;
  switch (image.depth()) {
    case CV_8U:
      scale = 1.0 / 255.0;
      break;
    case CV_16U:
      scale = 1.0 / 65535.0;
      break;
    case CV_32F:
      scale = 1.0;
      break;
    default:
      throw std::invalid_argument("DepthModel: unsupported pixel depth (need 8U, 16U or 32F)");
  }
  if (resize_mode_ == Resize::kMonodepth2)
    return monodepth2_input(image, order, card_.width, card_.height);
  const bool bgr = order == ColorOrder::kBGR;
  const cv::Size net(static_cast<int>(card_.width), static_cast<int>(card_.height));
  if (area_shrink_applies(image, net)) {
    // A shrink (every camera larger than the network): the area average straight from the
    // camera's pixels into the network's RGB planes, one pass over the frame.
    torch::Tensor t = torch::empty({1, 3, card_.height, card_.width}, torch::kFloat32);
    const std::array<int, 3> planes =
        ch == 1 ? std::array<int, 3>{0, 0, 0}
                : (bgr ? std::array<int, 3>{2, 1, 0} : std::array<int, 3>{0, 1, 2});
    area_shrink_planar(image, net, scale, planes, t.data_ptr<float>());
    return t;
  }
  // Enlarging an axis: the values of converting to RGB, then to float, then resizing, in an
  // order that touches each camera pixel once: the channel reorder (and grey's replication)
  // commutes with the per-channel resize, so it runs at the model's size; the float conversion runs
  // on row stripes in parallel. Four channels drop alpha first (a resize of 4 would cost more).
  cv::Mat src = image;
  if (ch == 4) cv::cvtColor(image, src, bgr ? cv::COLOR_BGRA2RGB : cv::COLOR_RGBA2RGB);
  cv::Mat f(src.rows, src.cols, CV_MAKETYPE(CV_32F, src.channels()));
  cv::parallel_for_(cv::Range(0, src.rows), [&](const cv::Range& rows) {
    src.rowRange(rows).convertTo(f.rowRange(rows), f.type(), scale);
  });
  cv::Mat resized;
  const bool shrink = f.cols > card_.width || f.rows > card_.height;
  cv::resize(f, resized, cv::Size(card_.width, card_.height), 0, 0,
             shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
  cv::Mat rgb = resized;
  if (src.channels() == 1) {
    cv::cvtColor(resized, rgb, cv::COLOR_GRAY2RGB);
  } else if (ch == 3 && bgr) {
    cv::cvtColor(resized, rgb, cv::COLOR_BGR2RGB);
  }
  if (!rgb.isContinuous()) rgb = rgb.clone();
  torch::Tensor t = torch::from_blob(rgb.data, {1, card_.height, card_.width, 3}, torch::kFloat32);
  return t.permute({0, 3, 1, 2}).contiguous();
}

DepthOutput DepthModel::infer(const cv::Mat& image, ColorOrder order, bool resize_to_input) {
  torch::Tensor x = preprocess(image, order);
  DepthOutput out = infer(x, false);
  out.image = std::move(x);
  if (resize_to_input) {
    c10::InferenceMode guard;
    out.disp = resize_bilinear(out.disp, image.rows, image.cols);
    out.depth = depth_from_disp(out.disp);
  }
  return out;
}

void DepthModel::fold_batch_norm() {
  encoder_->fold_batch_norm(fast_inference_);  // channels-last weights for the fast path
  decoder_->set_inference_weights(fast_inference_);
  folded_ = true;
}

void DepthModel::set_fast_inference(bool on) {
  fast_inference_ = on;
  if (folded_) fold_batch_norm();
}

void DepthModel::eval() {
  encoder_->eval();
  decoder_->eval();
}

void DepthModel::train(bool on) {
  encoder_->train(on);
  decoder_->train(on);
  if (on) {
    encoder_->clear_folded();
    decoder_->set_inference_weights(false);
    folded_ = false;
  }
}

void DepthModel::to(torch::Device device) {
  device_ = device;
  encoder_->to(device);
  decoder_->to(device);
  if (folded_) fold_batch_norm();  // folded weights follow the parameters
}

int64_t DepthModel::num_parameters() const {
  int64_t n = 0;
  for (const auto& p : encoder_->parameters()) n += p.numel();
  for (const auto& p : decoder_->parameters()) n += p.numel();
  return n;
}

}  // namespace core
}  // namespace rcvc_depth
