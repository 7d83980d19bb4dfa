#include "rcvc_depth/core/nets/deform_conv.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

#include "rcvc_depth/core/nets/conv_kernels.h"
#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

namespace F = torch::nn::functional;

namespace {

// Smallest 2^k + 1 >= n. grid_sample(align_corners=true) unnormalises by (n - 1) / 2; when
// that is a power of two, integer sample points map to exact integers, so floor() picks the
// same corners as torchvision (the offset gradient is one-sided at integer points).
int64_t exact_grid_size(int64_t n) {
  int64_t p = 1;
  while (p + 1 < n) p *= 2;
  return p + 1;
}

// dst[c] = w00 p00[c] + w01 p01[c] + w10 p10[c] + w11 p11[c] for c < n; CG > 0: n == CG
// known when compiled (the loop vectorised without a remainder).
template <typename scalar_t, int CG>
inline void blend(scalar_t* __restrict dst, int64_t n, scalar_t w00, const scalar_t* __restrict p00,
                  scalar_t w01, const scalar_t* __restrict p01, scalar_t w10,
                  const scalar_t* __restrict p10, scalar_t w11, const scalar_t* __restrict p11) {
  const int64_t m = CG > 0 ? CG : n;
  for (int64_t c = 0; c < m; ++c)
    dst[c] = w00 * p00[c] + w01 * p01[c] + w10 * p10[c] + w11 * p11[c];
}

// The sampled columns without autograd, in one pass (CPU): for output pixel (y, x), tap
// k = i*kw + j and channel c, the input read bilinearly at the tap moved by its offset
// (zero outside, as the header says), written to cols[b, y, x, k, c]. In this layout the
// C/G channels of a group are contiguous in the channels-last input and in the columns,
// so each sample point's four corners and weights serve C/G channels in one inner loop
// (grid_sample computes them once per channel plane of C/G = 8 channels).
template <typename scalar_t, int CG>
void deform_columns(const torch::Tensor& x_cl, const torch::Tensor& off_cl, torch::Tensor* cols,
                    int64_t kh, int64_t kw, int64_t stride, int64_t padding, int64_t dilation) {
  const int64_t B = x_cl.size(0), H = x_cl.size(1), W = x_cl.size(2), C = x_cl.size(3);
  const int64_t Ho = off_cl.size(1), Wo = off_cl.size(2), K = kh * kw;
  const int64_t G = off_cl.size(3) / (2 * K), Cg = C / G;
  const scalar_t* xp = x_cl.data_ptr<scalar_t>();
  const scalar_t* op = off_cl.data_ptr<scalar_t>();
  scalar_t* cp = cols->data_ptr<scalar_t>();
  at::parallel_for(0, B * Ho, 1, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / Ho, y = r % Ho;
      const scalar_t* in = xp + b * H * W * C;
      for (int64_t x = 0; x < Wo; ++x) {
        const scalar_t* o = op + (r * Wo + x) * 2 * G * K;
        scalar_t* c = cp + (r * Wo + x) * K * C;
        for (int64_t g = 0; g < G; ++g) {
          for (int64_t i = 0; i < kh; ++i) {
            const scalar_t ty = scalar_t(y * stride - padding + i * dilation);
            for (int64_t j = 0; j < kw; ++j, o += 2) {
              const scalar_t py = ty + o[0];
              const scalar_t px = scalar_t(x * stride - padding + j * dilation) + o[1];
              scalar_t* dst = c + (i * kw + j) * C + g * Cg;
              if (!(py > -1 && py < scalar_t(H) && px > -1 && px < scalar_t(W))) {
                std::fill(dst, dst + Cg, scalar_t(0));
                continue;
              }
              // floor(p) as a truncation of p + 1 > 0 (std::floor is a call without SSE4.1).
              const int64_t y0 = int64_t(py + 1) - 1, x0 = int64_t(px + 1) - 1;
              const scalar_t ly = py - scalar_t(y0), lx = px - scalar_t(x0), hy = 1 - ly,
                             hx = 1 - lx;
              // A corner outside counts zero: its weight is 0 and its index clamped inside.
              const bool in_y0 = y0 >= 0, in_y1 = y0 + 1 < H, in_x0 = x0 >= 0, in_x1 = x0 + 1 < W;
              const scalar_t w00 = in_y0 && in_x0 ? hy * hx : 0, w01 = in_y0 && in_x1 ? hy * lx : 0;
              const scalar_t w10 = in_y1 && in_x0 ? ly * hx : 0, w11 = in_y1 && in_x1 ? ly * lx : 0;
              const int64_t ya = std::max<int64_t>(y0, 0), yb = std::min<int64_t>(y0 + 1, H - 1);
              const int64_t xa = std::max<int64_t>(x0, 0), xb = std::min<int64_t>(x0 + 1, W - 1);
              const scalar_t* p00 = in + (ya * W + xa) * C + g * Cg;
              const scalar_t* p01 = in + (ya * W + xb) * C + g * Cg;
              const scalar_t* p10 = in + (yb * W + xa) * C + g * Cg;
              const scalar_t* p11 = in + (yb * W + xb) * C + g * Cg;
              blend<scalar_t, CG>(dst, Cg, w00, p00, w01, p01, w10, p10, w11, p11);
            }
          }
        }
      }
    }
  });
}

// deform_conv2d where no gradient is needed (CPU): the columns in one pass, then one
// 1x1 convolution with the weight in the columns' (tap, channel) order.
torch::Tensor deform_conv2d_direct(const torch::Tensor& input, const torch::Tensor& offset,
                                   const torch::Tensor& weight, const torch::Tensor& bias,
                                   int64_t stride, int64_t padding, int64_t dilation, int64_t Ho,
                                   int64_t Wo) {
  const int64_t B = input.size(0), C = input.size(1), O = weight.size(0);
  const int64_t K = weight.size(2) * weight.size(3);
  const torch::Tensor x_cl = input.permute({0, 2, 3, 1}).contiguous();
  const torch::Tensor off_cl = offset.permute({0, 2, 3, 1}).contiguous();
  torch::Tensor cols = torch::empty({B, Ho, Wo, K, C}, input.options());
  AT_DISPATCH_FLOATING_TYPES(input.scalar_type(), "deform_columns", [&] {
    const int64_t Cg = C / (offset.size(1) / (2 * K));
    auto run = Cg == 8 ? deform_columns<scalar_t, 8>  // OffsetNet's f_dc: 64 channels, G = 8
                       : deform_columns<scalar_t, 0>;
    run(x_cl, off_cl, &cols, weight.size(2), weight.size(3), stride, padding, dilation);
  });
  // A 1x1 convolution of the columns as a channels-last [B, K*C, Ho, Wo] map (oneDNN: the
  // BLAS behind addmm took 230 ms for this product at 320x96 here, oneDNN a few).
  const torch::Tensor w = weight.permute({0, 2, 3, 1}).reshape({O, K * C, 1, 1});
  return inference_conv2d(cols.view({B, Ho, Wo, K * C}).permute({0, 3, 1, 2}), w, bias, 1, 0);
}

}  // namespace

torch::Tensor deform_conv2d(const torch::Tensor& input, const torch::Tensor& offset,
                            const torch::Tensor& weight, const torch::Tensor& bias, int64_t stride,
                            int64_t padding, int64_t dilation) {
  TORCH_CHECK(input.defined() && input.dim() == 4,
              "deform_conv2d: input must be [B, C, H, W], got ",
              input.defined() ? input.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(offset.defined() && offset.dim() == 4,
              "deform_conv2d: offset must be [B, 2*G*kh*kw, Ho, Wo], got ",
              offset.defined() ? offset.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(weight.defined() && weight.dim() == 4,
              "deform_conv2d: weight must be [O, C, kh, kw], got ",
              weight.defined() ? weight.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(stride >= 1 && dilation >= 1 && padding >= 0,
              "deform_conv2d: need stride >= 1, dilation >= 1, padding >= 0; got stride ", stride,
              ", dilation ", dilation, ", padding ", padding);
  TORCH_CHECK(input.is_floating_point(), "deform_conv2d: input must be floating point, got ",
              input.scalar_type());
  TORCH_CHECK(offset.scalar_type() == input.scalar_type() &&
                  weight.scalar_type() == input.scalar_type() &&
                  (!bias.defined() || bias.scalar_type() == input.scalar_type()),
              "deform_conv2d: input, offset, weight and bias must share one dtype; got ",
              input.scalar_type(), ", ", offset.scalar_type(), ", ", weight.scalar_type(),
              bias.defined() ? ", " : "", bias.defined() ? c10::toString(bias.scalar_type()) : "");
  TORCH_CHECK(offset.device() == input.device() && weight.device() == input.device() &&
                  (!bias.defined() || bias.device() == input.device()),
              "deform_conv2d: input, offset, weight and bias must be on one device");

  const int64_t B = input.size(0), C = input.size(1), H = input.size(2), W = input.size(3);
  const int64_t O = weight.size(0), kh = weight.size(2), kw = weight.size(3), K = kh * kw;
  TORCH_CHECK(weight.size(1) == C, "deform_conv2d: weight ", weight.sizes(), " expects ",
              weight.size(1), " input channels but input ", input.sizes(), " has ", C);
  TORCH_CHECK(K > 0, "deform_conv2d: empty kernel ", weight.sizes());
  TORCH_CHECK(!bias.defined() || (bias.dim() == 1 && bias.size(0) == O), "deform_conv2d: bias ",
              bias.defined() ? bias.sizes() : c10::IntArrayRef{}, " must be [", O, "] for weight ",
              weight.sizes());
  const int64_t Ho = (H + 2 * padding - dilation * (kh - 1) - 1) / stride + 1;
  const int64_t Wo = (W + 2 * padding - dilation * (kw - 1) - 1) / stride + 1;
  TORCH_CHECK(Ho > 0 && Wo > 0, "deform_conv2d: input ", input.sizes(), " is too small for a ", kh,
              "x", kw, " kernel with stride ", stride, ", padding ", padding, ", dilation ",
              dilation);
  TORCH_CHECK(offset.size(0) == B, "deform_conv2d: offset batch ", offset.size(0),
              " differs from input batch ", B);
  TORCH_CHECK(offset.size(1) > 0 && offset.size(1) % (2 * K) == 0, "deform_conv2d: offset has ",
              offset.size(1), " channels, expected 2*G*kh*kw (a positive multiple of ", 2 * K, ")");
  const int64_t G = offset.size(1) / (2 * K);
  TORCH_CHECK(C % G == 0, "deform_conv2d: input channels ", C,
              " are not divisible by the deformable groups G = ", G, " (offset channels ",
              offset.size(1), ")");
  TORCH_CHECK(offset.size(2) == Ho && offset.size(3) == Wo, "deform_conv2d: offset spatial size ",
              offset.size(2), "x", offset.size(3), " differs from the output size ", Ho, "x", Wo,
              " (input ", H, "x", W, ", stride ", stride, ", padding ", padding, ", dilation ",
              dilation, ")");

  const bool no_gradient = !torch::GradMode::is_enabled() ||
                           (!input.requires_grad() && !offset.requires_grad() &&
                            !weight.requires_grad() && !(bias.defined() && bias.requires_grad()));
  if (no_gradient && switches().direct_deform && input.device().is_cpu() &&
      (input.scalar_type() == torch::kFloat || input.scalar_type() == torch::kDouble)) {
    return deform_conv2d_direct(input, offset, weight, bias, stride, padding, dilation, Ho, Wo);
  }

  // Zero rows/columns at the bottom/right do not change any sample or gradient (outside
  // the image is zero either way) and make the normalisation exact; their input gradient
  // is cut off by pad's backward.
  const int64_t Hp = exact_grid_size(H), Wp = exact_grid_size(W);
  const double sy = 2.0 / static_cast<double>(Hp - 1), sx = 2.0 / static_cast<double>(Wp - 1);
  torch::Tensor grid;
  {
    // Normalised sample points [B, G, K, 2 (y, x), Ho, Wo], computed in the offset's own
    // layout (no strided copies before the one that builds the grid); scoped to free early.
    const auto opts = offset.options().requires_grad(false);
    const torch::Tensor tap_y = (torch::arange(Ho, opts) * stride - padding).view({1, 1, Ho, 1}) +
                                (torch::arange(kh, opts) * dilation).view({kh, 1, 1, 1});
    const torch::Tensor tap_x = (torch::arange(Wo, opts) * stride - padding).view({1, 1, 1, Wo}) +
                                (torch::arange(kw, opts) * dilation).view({1, kw, 1, 1});
    const torch::Tensor base = torch::stack({(tap_y * sy - 1.0).expand({kh, kw, Ho, Wo}),
                                             (tap_x * sx - 1.0).expand({kh, kw, Ho, Wo})},
                                            2)
                                   .view({K, 2, Ho, Wo});
    const torch::Tensor scale = torch::tensor({sy, sx}, opts).view({2, 1, 1});
    const torch::Tensor p = offset.reshape({B, G, K, 2, Ho, Wo}) * scale + base;
    grid = torch::stack({p.select(3, 1), p.select(3, 0)}, -1).view({B * G, K * Ho, Wo, 2});
  }

  torch::Tensor x = input;
  if (Hp != H || Wp != W) x = F::pad(x, F::PadFuncOptions({0, Wp - W, 0, Hp - H}));
  x = x.reshape({B * G, C / G, Hp, Wp});

  // One grid_sample over every group and kernel tap: [B*G, C/G, K*Ho, Wo] is, in memory,
  // the im2col matrix [B, C*K, Ho, Wo] in weight's (c, i, j) order, so no copy is needed.
  const torch::Tensor cols = F::grid_sample(x, grid,
                                            F::GridSampleFuncOptions()
                                                .mode(torch::kBilinear)
                                                .padding_mode(torch::kZeros)
                                                .align_corners(true))
                                 .view({B, C * K, Ho, Wo});
  // A 1x1 convolution, not matmul: LibTorch's oneDNN convolution is several times faster
  // here than the generic BLAS behind matmul. With autograd, on a channels-last copy:
  // oneDNN's backward over 576 NCHW channels was 9x slower (core/nets/conv_kernels.h). Without,
  // oneDNN directly (inference_conv2d: LibTorch's own choice at small maps is im2col + BLAS).
  const torch::Tensor w = weight.reshape({O, C * K, 1, 1});
  if (torch::GradMode::is_enabled()) return torch::conv2d(training_layout(cols), w, bias);
  return inference_conv2d(cols, w, bias, 1, 0);
}

DeformConv2dImpl::DeformConv2dImpl(const DeformConv2dOptions& options) : options_(options) {
  TORCH_CHECK(
      options_.in_channels() > 0 && options_.out_channels() > 0 && options_.kernel_size() > 0,
      "DeformConv2d: in_channels, out_channels and kernel_size must be positive; got ",
      options_.in_channels(), ", ", options_.out_channels(), ", ", options_.kernel_size());
  const int64_t k = options_.kernel_size();
  weight = register_parameter(
      "weight", torch::empty({options_.out_channels(), options_.in_channels(), k, k}));
  bias = register_parameter("bias", torch::empty({options_.out_channels()}));
  reset_parameters();
}

void DeformConv2dImpl::reset_parameters() {
  // torch::nn::Conv2d's init, so a DeformConv2d starts like the conv it replaces.
  torch::NoGradGuard no_grad;
  torch::nn::init::kaiming_uniform_(weight, std::sqrt(5.0));
  const double fan_in = static_cast<double>(weight.size(1) * weight.size(2) * weight.size(3));
  const double bound = 1.0 / std::sqrt(fan_in);
  torch::nn::init::uniform_(bias, -bound, bound);
}

int64_t DeformConv2dImpl::offset_channels(int64_t deformable_groups) const {
  return 2 * deformable_groups * options_.kernel_size() * options_.kernel_size();
}

torch::Tensor DeformConv2dImpl::forward(const torch::Tensor& input, const torch::Tensor& offset) {
  TORCH_CHECK(input.dim() == 4 && input.size(1) == options_.in_channels(),
              "DeformConv2d: input must be [B, ", options_.in_channels(), ", H, W], got ",
              input.sizes());
  return deform_conv2d(input, offset, weight, bias, options_.stride(), options_.padding(),
                       options_.dilation());
}

}  // namespace core
}  // namespace rcvc_depth
