#include "rcvc_depth/core/losses/vda_loss.h"

namespace rcvc_depth {
namespace core {
namespace {

torch::Tensor xyz(const torch::Tensor& points) {
  TORCH_CHECK(points.dim() == 3 && (points.size(1) == 3 || points.size(1) == 4),
              "VDA: points must be [B,3,n] or [B,4,n], got ", points.sizes());
  return points.slice(1, 0, 3);
}

torch::Tensor dims_tensor(const VoxelGridConfig& cfg, const torch::TensorOptions& o) {
  return torch::tensor({cfg.nx, cfg.ny, cfg.nz}, o.dtype(torch::kLong));
}

// Linear cell index x + y nx + z nx ny of integer cell coordinates [.., 3].
torch::Tensor linear_index(const torch::Tensor& cell, const VoxelGridConfig& cfg) {
  return cell.select(-1, 0) + cell.select(-1, 1) * cfg.nx + cell.select(-1, 2) * (cfg.nx * cfg.ny);
}

// Forward: exact counts by scatter-add. Backward: the per-axis tent STE.
class VoxelCountFunction : public torch::autograd::Function<VoxelCountFunction> {
 public:
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& coords,
                               int64_t nx, int64_t ny, int64_t nz) {
    VoxelGridConfig cfg;
    cfg.nx = nx;
    cfg.ny = ny;
    cfg.nz = nz;
    ctx->save_for_backward({coords});
    ctx->saved_data["nx"] = nx;
    ctx->saved_data["ny"] = ny;
    ctx->saved_data["nz"] = nz;
    const torch::Tensor cell = coords.floor().to(torch::kLong);  // [B, n, 3]
    const torch::Tensor inside =
        ((cell >= 0) & (cell < dims_tensor(cfg, coords.options()))).all(-1);  // [B, n]
    const torch::Tensor idx = linear_index(cell, cfg).masked_fill(inside.logical_not(), 0);
    return torch::zeros({coords.size(0), cfg.cells()}, coords.options())
        .scatter_add_(1, idx, inside.to(coords.scalar_type()));
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const torch::Tensor coords = ctx->get_saved_variables()[0];
    VoxelGridConfig cfg;
    cfg.nx = ctx->saved_data["nx"].toInt();
    cfg.ny = ctx->saved_data["ny"].toInt();
    cfg.nz = ctx->saved_data["nz"].toInt();
    const torch::Tensor g = grads[0];  // [B, cells]
    const torch::Tensor dims = dims_tensor(cfg, coords.options());
    const torch::Tensor cell = coords.floor().to(torch::kLong);
    const torch::Tensor in_axis = (cell >= 0) & (cell < dims);  // [B, n, 3]
    torch::Tensor grad = torch::zeros_like(coords);
    for (int64_t a = 0; a < 3; ++a) {
      // The other axes keep their hard membership.
      torch::Tensor others = torch::ones_like(in_axis.select(-1, 0));
      for (int64_t b = 0; b < 3; ++b) {
        if (b != a) others = others & in_axis.select(-1, b);
      }
      const torch::Tensor ua = coords.select(-1, a);
      const torch::Tensor lower = (ua - 0.5).floor().to(torch::kLong);  // cell centre below u
      torch::Tensor ga = torch::zeros_like(ua);
      for (int64_t k = 0; k < 2; ++k) {
        const torch::Tensor ja = lower + k;
        const torch::Tensor valid = others & (ja >= 0) & (ja < dims[a]);
        torch::Tensor c = cell.clone();
        c.select(-1, a).copy_(ja);
        const torch::Tensor idx = linear_index(c, cfg).masked_fill(valid.logical_not(), 0);
        const torch::Tensor dist = ua - (ja.to(ua.scalar_type()) + 0.5);
        const torch::Tensor slope = -torch::sign(dist) * (dist.abs() < 1).to(ua.scalar_type());
        ga = ga + torch::gather(g, 1, idx) * slope * valid.to(ua.scalar_type());
      }
      grad.select(-1, a).copy_(ga);
    }
    return {grad, torch::Tensor(), torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

VoxelBounds voxel_bounds(const torch::Tensor& points_t, const VoxelGridConfig& cfg) {
  torch::NoGradGuard no_grad;
  const torch::Tensor p = xyz(points_t).detach();
  VoxelBounds b;
  if (cfg.adaptive) {
    const torch::Tensor q = torch::tensor({cfg.low_quantile, cfg.high_quantile}, p.options());
    const torch::Tensor qs = torch::quantile(p, q, 2);  // [2, B, 3]
    torch::Tensor lo = qs[0], hi = qs[1];
    // A degenerate cloud (e.g. a collapsed prediction) must not make voxels vanish.
    const torch::Tensor size =
        torch::max(hi - lo, 1e-3 * (lo.abs() + hi.abs()).mean(1, true) + 1e-6);
    b.lo = lo - cfg.margin * size;
    b.hi = hi + cfg.margin * size;
  } else {
    const int64_t n = p.size(0);
    b.lo = torch::tensor({cfg.metric_min[0], cfg.metric_min[1], cfg.metric_min[2]}, p.options())
               .unsqueeze(0)
               .repeat({n, 1});
    b.hi = torch::tensor({cfg.metric_max[0], cfg.metric_max[1], cfg.metric_max[2]}, p.options())
               .unsqueeze(0)
               .repeat({n, 1});
  }
  return b;
}

torch::Tensor voxel_coordinates(const torch::Tensor& points, const VoxelBounds& b,
                                const VoxelGridConfig& cfg) {
  const torch::Tensor dims =
      torch::tensor({double(cfg.nx), double(cfg.ny), double(cfg.nz)}, points.options());
  const torch::Tensor delta = (b.hi - b.lo) / dims;  // [B, 3]
  return (xyz(points).transpose(1, 2) - b.lo.unsqueeze(1)) / delta.unsqueeze(1);
}

torch::Tensor voxel_counts(const torch::Tensor& coords, const VoxelGridConfig& cfg) {
  return VoxelCountFunction::apply(coords, cfg.nx, cfg.ny, cfg.nz);
}

torch::Tensor voxel_counts_reference(const torch::Tensor& coords, const VoxelGridConfig& cfg) {
  const int64_t cells = cfg.cells();
  const auto opt = coords.options();
  // Cell coordinates of every cell j: [cells, 3].
  const torch::Tensor j = torch::arange(cells, opt.dtype(torch::kLong));
  // Integer division (LibTorch's `/` on integer tensors is true division).
  const torch::Tensor jc = torch::stack({j % cfg.nx, torch::div(j, cfg.nx, "floor") % cfg.ny,
                                         torch::div(j, cfg.nx * cfg.ny, "floor")},
                                        1);
  // nu(P): the voxel index of each point, -1 outside the grid (matches no cell).
  const torch::Tensor cell = coords.detach().floor().to(torch::kLong);
  const torch::Tensor inside = ((cell >= 0) & (cell < dims_tensor(cfg, opt))).all(-1);
  const torch::Tensor V = linear_index(cell, cfg).masked_fill(inside.logical_not(), -1);  // [B, n]
  const int64_t n = coords.size(1);
  // C_j = n - || sign(|V - j|) ||_1  (paper), exact in floating point.
  const torch::Tensor diff = (V.unsqueeze(2) - j.view({1, 1, cells})).abs();  // [B, n, cells]
  const torch::Tensor hard_counts = double(n) - torch::sign(diff).to(opt.dtype()).sum(1);
  // The STE: per axis a tent around the cell centre, other axes hard (see header).
  const torch::Tensor u = coords.unsqueeze(2);  // [B, n, 1, 3]
  const torch::Tensor centre = (jc.to(opt.dtype()) + 0.5).view({1, 1, cells, 3});
  const torch::Tensor soft = 1 - torch::clamp((u - centre).abs(), 0, 1);  // 1 - Htanh(|.|)
  const torch::Tensor hard = (cell.unsqueeze(2) == jc.view({1, 1, cells, 3})).to(opt.dtype());
  torch::Tensor surrogate = torch::zeros({coords.size(0), cells}, opt);
  for (int64_t a = 0; a < 3; ++a) {
    torch::Tensor term = soft.select(-1, a);
    for (int64_t b = 0; b < 3; ++b) {
      if (b != a) term = term * hard.select(-1, b);
    }
    surrogate = surrogate + term.sum(1);
  }
  return hard_counts + (surrogate - surrogate.detach());
}

torch::Tensor kl_from_counts(const torch::Tensor& counts_t, const torch::Tensor& counts_s,
                             double smoothing) {
  TORCH_CHECK(smoothing > 0, "VDA: smoothing must be > 0, got ", smoothing);
  const double cells = double(counts_t.size(1));
  // a per batch element, from frame t's in-grid count (no gradient through a).
  const torch::Tensor a = (smoothing * counts_t.sum(1, true) / cells).clamp_min(1e-12).detach();
  const torch::Tensor rho_t = (counts_t + a) / (counts_t.sum(1, true) + a * cells);
  const torch::Tensor rho_s = (counts_s + a) / (counts_s.sum(1, true) + a * cells);
  return (rho_t * (torch::log(rho_t) - torch::log(rho_s))).sum(1);
}

torch::Tensor vda_loss(const torch::Tensor& points_t, const torch::Tensor& points_s,
                       const VoxelGridConfig& cfg) {
  const VoxelBounds b = voxel_bounds(points_t, cfg);
  const torch::Tensor ct = voxel_counts(voxel_coordinates(points_t, b, cfg), cfg);
  const torch::Tensor cs = voxel_counts(voxel_coordinates(points_s, b, cfg), cfg);
  return kl_from_counts(ct, cs, cfg.smoothing).mean();
}

torch::Tensor vda_loss_reference(const torch::Tensor& points_t, const torch::Tensor& points_s,
                                 const VoxelGridConfig& cfg) {
  const VoxelBounds b = voxel_bounds(points_t, cfg);
  const torch::Tensor ct = voxel_counts_reference(voxel_coordinates(points_t, b, cfg), cfg);
  const torch::Tensor cs = voxel_counts_reference(voxel_coordinates(points_s, b, cfg), cfg);
  return kl_from_counts(ct, cs, cfg.smoothing).mean();
}

torch::Tensor point_cloud_loss(const torch::Tensor& points_t, const torch::Tensor& points_s) {
  return (xyz(points_t) - xyz(points_s)).abs().sum(1).mean();
}

}  // namespace core
}  // namespace rcvc_depth
