#!/usr/bin/python3
"""Independent reference values of the voxel density alignment loss (L_VDA).

    /usr/bin/python3 test/python/vda_reference.py --out DIR [--seed 0]

Plain float64 numpy and Python loops over points and cells, from the
definitions (paper, "Voxel density alignment loss", and
``include/rcvc_depth/core/losses/vda_loss.h`` where the package departs from
the paper): nothing of the C++ code is used.

* Bounds: adaptive: per axis the low/high quantiles (numpy ``quantile``, linear
  interpolation) of the frame-t cloud, the box's size per axis
  ``max(hi - lo, 1e-3 * mean_axes(|lo| + |hi|) + 1e-6)`` and the box grown by
  ``margin * size`` on each side; otherwise the metric box.
* Cells: delta = (hi - lo) / N_axis, point i in cell (floor((x - lo_x) / dx),
  ...), linear index x + y N_x + z N_x N_y (the paper's nu(P)); points outside
  the grid are not counted.
* Densities, additively smoothed: a = smoothing * n_t / N (n_t: frame t's
  counted points, N cells), rho~ = (C + a) / (n + a N); per batch element
  KL(rho~_t || rho~_s) = sum_j rho~_t log(rho~_t / rho~_s); the loss is the batch
  mean. ``paper_kl`` is the paper's bare KL of C / n (finite only when every cell
  of the source cloud is populated).
* Gradient (the header's straight-through estimator): dL/dC from the KL
  formula (a held constant):
      dKL/dC_t,k = (log(rho~_t,k / rho~_s,k) - KL) / (n_t + a N),
      dKL/dC_s,k = (1 - rho~_t,k / rho~_s,k) / (n_s + a N),
  and per point and axis a, over every cell j_a of that axis with the other
  two axes at the point's own (in-grid) cell,
      dC_j / du_a = -sign(u_a - (j_a + 1/2)) [|u_a - (j_a + 1/2)| < 1],
  du_a / dx_a = 1 / delta_a.

No point of either cloud lies within 1e-4 cells of a cell boundary or a cell
centre on any axis (such points are nudged by 3e-3 cells and the bounds are
recomputed until none is left): float32 rounding in the C++ code can then not
move a point to another cell or across a kink of the tent.

Writes ``DIR/cases.rcvc`` (card ``format: rcvc-reference``), per case
``caseN.``: ``points_t``, ``points_s`` [B,3,n]; the grid ``dims`` int64 [3],
``adaptive`` int64 [1], ``smoothing``, ``low_quantile``, ``high_quantile``,
``margin`` [1], ``metric_min``, ``metric_max`` [3]; the reference ``lo``,
``hi`` [B,3], ``counts_t``, ``counts_s`` [B,N], ``kl`` [B], ``loss`` [1],
``paper_kl`` [B] (NaN where not finite), ``grad_t``, ``grad_s`` [B,3,n].
"""

import argparse
import math
import os
import sys
from collections import OrderedDict

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

import numpy as np  # noqa: E402

import rcvc_checkpoint  # noqa: E402

CASES = [
    # A small grid, Gaussian clouds, two batch elements.
    dict(B=2, n=400, dims=(4, 3, 5), adaptive=True, smoothing=5.0, kind="gauss"),
    # The default grid (40 x 24 x 40) on a depth-camera-like cloud.
    dict(B=1, n=3000, dims=(40, 24, 40), adaptive=True, smoothing=5.0, kind="camera"),
    # The metric box, with points outside it.
    dict(B=2, n=1000, dims=(10, 6, 10), adaptive=False, smoothing=1.0, kind="camera"),
    # Few cells, every one populated, almost no smoothing: the paper's bare KL.
    dict(B=1, n=4000, dims=(2, 2, 2), adaptive=True, smoothing=1e-9, kind="uniform"),
    # Other quantiles and margin, odd sizes.
    dict(B=1, n=777, dims=(7, 5, 3), adaptive=True, smoothing=2.0, kind="gauss",
         low_quantile=0.05, high_quantile=0.9, margin=0.2),
]
METRIC_MIN = (-20.0, -3.0, 0.5)
METRIC_MAX = (20.0, 3.0, 80.0)


def bounds(points_t, c):
    """lo, hi [B, 3] from the frame-t cloud [B, 3, n] (float64)."""
    B = points_t.shape[0]
    if not c["adaptive"]:
        return (np.tile(np.array(METRIC_MIN), (B, 1)), np.tile(np.array(METRIC_MAX), (B, 1)))
    lo = np.zeros((B, 3))
    hi = np.zeros((B, 3))
    for b in range(B):
        for a in range(3):
            lo[b, a] = np.quantile(points_t[b, a], c["low_quantile"])
            hi[b, a] = np.quantile(points_t[b, a], c["high_quantile"])
        floor = 1e-3 * np.mean(np.abs(lo[b]) + np.abs(hi[b])) + 1e-6
        for a in range(3):
            size = max(hi[b, a] - lo[b, a], floor)
            lo[b, a] -= c["margin"] * size
            hi[b, a] += c["margin"] * size
    return lo, hi


def voxel_u(points, lo, hi, dims):
    """Unfloored voxel coordinates [B, n, 3] and delta [B, 3]."""
    delta = (hi - lo) / np.array(dims, np.float64)
    return (points.transpose(0, 2, 1) - lo[:, None, :]) / delta[:, None, :], delta


def counts(u, dims):
    nx, ny, nz = dims
    B, n, _ = u.shape
    C = np.zeros((B, nx * ny * nz))
    for b in range(B):
        for i in range(n):
            ix, iy, iz = (int(math.floor(u[b, i, a])) for a in range(3))
            if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
                C[b, ix + iy * nx + iz * nx * ny] += 1
    return C


def kl_and_dc(Ct, Cs, smoothing):
    """KL [B], dKL/dC_t and dKL/dC_s [B, N], the paper's bare KL [B]."""
    B, N = Ct.shape
    kl, gt, gs, paper = np.zeros(B), np.zeros((B, N)), np.zeros((B, N)), np.zeros(B)
    for b in range(B):
        nt, ns = Ct[b].sum(), Cs[b].sum()
        a = smoothing * nt / N
        zt, zs = nt + a * N, ns + a * N
        rt, rs = (Ct[b] + a) / zt, (Cs[b] + a) / zs
        kl[b] = np.sum(rt * np.log(rt / rs))
        gt[b] = (np.log(rt / rs) - kl[b]) / zt
        gs[b] = (1 - rt / rs) / zs
        pt, ps = Ct[b] / nt, Cs[b] / ns
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(pt > 0, pt * np.log(pt / ps), 0.0)
        paper[b] = terms.sum() if np.all(np.isfinite(terms)) else np.nan
    return kl, gt, gs, paper


def point_grad(u, delta, dC, dims):
    """dL/dpoints [B, 3, n] from dL/dC [B, N] by the per-axis tent STE."""
    nx, ny, nz = dims
    B, n, _ = u.shape
    g = np.zeros((B, 3, n))
    for b in range(B):
        for i in range(n):
            cell = [int(math.floor(u[b, i, a])) for a in range(3)]
            for a in range(3):
                others = [cell[k] for k in range(3) if k != a]
                others_dims = [dims[k] for k in range(3) if k != a]
                if not all(0 <= o < d for o, d in zip(others, others_dims)):
                    continue
                s = 0.0
                for ja in range(dims[a]):
                    dist = u[b, i, a] - (ja + 0.5)
                    if abs(dist) >= 1:
                        continue
                    j = list(cell)
                    j[a] = ja
                    s += dC[b, j[0] + j[1] * nx + j[2] * nx * ny] * -np.sign(dist)
                g[b, a, i] = s / delta[b, a]
    return g


def draw(c, rng):
    B, n = c["B"], c["n"]
    if c["kind"] == "gauss":
        p = rng.normal(size=(B, 3, n)) * np.array([2.0, 0.7, 3.0])[None, :, None]
        p[:, 2] += 10
    elif c["kind"] == "uniform":
        p = rng.uniform(-1, 1, size=(B, 3, n))
    else:  # a camera-like cloud: depth 1-70 m, wide in x, narrow in y
        z = 1 + rng.exponential(12, size=(B, n)).clip(0, 69)
        x = z * rng.uniform(-0.6, 0.6, size=(B, n))
        y = z * rng.uniform(-0.05, 0.15, size=(B, n))
        p = np.stack([x, y, z], 1)
    return p.astype(np.float32)


def motion(p, rng):
    """Frame t+m's cloud in frame t: the cloud moved a little, some points replaced."""
    q = p.astype(np.float64) + rng.normal(size=p.shape) * 0.05 * p.std(axis=2, keepdims=True)
    q[:, 2] *= 1.03
    k = p.shape[2] // 10
    q[:, :, :k] = q[:, :, -k:][:, :, ::-1] + 0.3
    return q.astype(np.float32)


def clean(pt, ps, c):
    """Nudge points off cell boundaries and centres until none is within 1e-4 cells."""
    for _ in range(50):
        lo, hi = bounds(pt.astype(np.float64), c)
        bad_any = False
        for p in (pt, ps):
            u, delta = voxel_u(p.astype(np.float64), lo, hi, c["dims"])
            frac = np.abs(2 * u - np.round(2 * u))  # distance to a half-integer, x2
            bad = frac < 2e-4  # [B, n, 3]
            if bad.any():
                bad_any = True
                step = 3e-3 * delta[:, None, :] * bad  # [B, n, 3]
                p += step.transpose(0, 2, 1).astype(np.float32)
        if not bad_any:
            return pt, ps
    raise RuntimeError("could not move the points off the cell boundaries")


def make_case(c, rng):
    c = dict(dict(low_quantile=0.01, high_quantile=0.99, margin=0.05), **c)
    pt = draw(c, rng)
    ps = motion(pt, rng)
    pt, ps = clean(pt, ps, c)
    t64, s64 = pt.astype(np.float64), ps.astype(np.float64)
    lo, hi = bounds(t64, c)
    ut, delta = voxel_u(t64, lo, hi, c["dims"])
    us, _ = voxel_u(s64, lo, hi, c["dims"])
    Ct, Cs = counts(ut, c["dims"]), counts(us, c["dims"])
    kl, dct, dcs, paper = kl_and_dc(Ct, Cs, c["smoothing"])
    B = c["B"]
    grad_t = point_grad(ut, delta, dct / B, c["dims"])
    grad_s = point_grad(us, delta, dcs / B, c["dims"])
    f = lambda a: np.asarray(a, np.float32)  # noqa: E731
    res = OrderedDict()
    res["points_t"] = pt
    res["points_s"] = ps
    res["dims"] = np.array(c["dims"], np.int64)
    res["adaptive"] = np.array([int(c["adaptive"])], np.int64)
    for k in ("smoothing", "low_quantile", "high_quantile", "margin"):
        res[k] = f([c[k]])
    res["metric_min"] = f(METRIC_MIN)
    res["metric_max"] = f(METRIC_MAX)
    res["lo"] = f(lo)
    res["hi"] = f(hi)
    res["counts_t"] = f(Ct)
    res["counts_s"] = f(Cs)
    res["kl"] = f(kl)
    res["loss"] = f([kl.mean()])
    res["paper_kl"] = f(paper)
    res["grad_t"] = f(grad_t)
    res["grad_s"] = f(grad_s)
    return res, Ct.sum() / (B * c["n"]), Cs.sum() / (B * c["n"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    tensors = OrderedDict()
    for n, c in enumerate(CASES):
        res, in_t, in_s = make_case(c, rng)
        for k, v in res.items():
            tensors["case%d.%s" % (n, k)] = v
        print("case%d: B=%d n=%d grid %s %s smoothing %g: %.1f%% / %.1f%% of the points "
              "counted, loss %.6g, paper KL %s, max |grad| %.3g / %.3g"
              % (n, c["B"], c["n"], "x".join(map(str, c["dims"])),
                 "adaptive" if c["adaptive"] else "metric", c["smoothing"], 100 * in_t,
                 100 * in_s, res["loss"][0], res["paper_kl"],
                 np.abs(res["grad_t"]).max(), np.abs(res["grad_s"]).max()))
    path = os.path.join(args.out, "cases.rcvc")
    rcvc_checkpoint.write_checkpoint(
        path, OrderedDict([("format", "rcvc-reference"), ("cases", len(CASES))]), tensors)
    print("wrote", path)


if __name__ == "__main__":
    main()
