#!/usr/bin/python3
"""Independent reference values of the Monodepth2 photometric and smoothness losses.

    /usr/bin/python3 test/python/photometric_reference.py --out DIR [--seed 0]
    /usr/bin/python3 test/python/photometric_reference.py --objective IN.rcvc --out OUT.rcvc

Written from Monodepth2's published definitions (Godard et al. 2019,
``layers.py`` SSIM / get_smooth_loss, ``trainer.py`` compute_reprojection_loss /
compute_losses), in float64 numpy (SSIM, L1, smoothness) and float64 torch
(bilinear resizing, ``grid_sample`` warping); nothing of the C++ code is used.

* SSIM: 3x3 windows of the reflection-padded images (numpy ``pad(mode='reflect')``,
  the window mean as the sum of the 9 shifted copies / 9), biased (population)
  variances, C1 = 0.01^2, C2 = 0.03^2, ``clip((1 - SSIM) / 2, 0, 1)``.
* reprojection = 0.85 * mean_c SSIM-error + 0.15 * mean_c |target - pred|.
* photometric: per-pixel minimum over the warped sources; with auto-masking the
  identity reprojection (minimum over the unwarped sources) + 1e-5 enters the
  minimum first, and the pixel is kept where a warped source wins. Monodepth2
  adds randn * 1e-5 to the identity; this package adds the constant 1e-5
  (deterministic), so the reference does that.
* smoothness: disparity divided by its per-image mean (+ 1e-7), |d_x disp*|
  e^{-mean_c |d_x I|} and the same in y, each averaged, summed.

First form (``--out DIR``): random cases, written to ``DIR/cases.rcvc`` (card
``format: rcvc-reference``), per case ``caseN.``:

* ``target`` [B,3,H,W], ``warped`` [S,B,3,H,W], ``sources`` [S,B,3,H,W],
  ``disp`` [B,1,h,w], ``image`` [B,3,h,w] (the smoothness inputs; h x w
  differs from H x W);
* ``ssim`` [B,3,H,W] (SSIM error of warped[0] against target, per channel),
  ``reprojection`` [S,B,1,H,W] (each warped source against the target),
  ``identity`` [B,1,H,W], ``min_error`` [B,1,H,W], ``automask`` [B,1,H,W]
  (1 where a warped source wins, float), ``margin`` [B,1,H,W] (|identity -
  warped minimum|: how far the pixel is from a tie), ``loss`` [1] (mean of
  min_error), ``loss_nomask`` [1] (mean of the warped minimum alone),
  ``smoothness`` [1].

Second form (``--objective``): IN holds what the C++ test fed its objective
(``image_m1``, ``image_0``, ``image_p1`` [B,3,H,W], ``K`` [B,4,4], ``T_m1``,
``T_p1`` [B,4,4] target -> source, ``disp_0..disp_3`` [B,1,H/2^s,W/2^s],
``min_depth``, ``max_depth``, ``alpha`` [1]); OUT gets Monodepth2's multi-scale
objective on them: every disparity bilinearly upsampled (align_corners false)
to H x W, depth = 1 / (1/max + (1/min - 1/max) disp), the sources warped with
BackprojectDepth / Project3D (eps 1e-7) and ``grid_sample`` (bilinear, border,
align_corners true), photometric with auto-masking per scale, smoothness of
``disp_s`` against the target box-averaged to its size (2^s x 2^s means, what
an area resize is when the size divides) divided by 2^s, and the mean over
scales: ``photometric``, ``smoothness``, ``total`` = photometric + alpha
smoothness [1], ``error_map`` [B,1,H,W] and ``automask`` at scale 0.
"""

import argparse
import os
import sys
from collections import OrderedDict

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

import rcvc_checkpoint  # noqa: E402

C1 = 0.01 ** 2
C2 = 0.03 ** 2
SSIM_WEIGHT = 0.85
IDENTITY_TIE_BREAK = 1e-5


# --------------------------------------------------------------------------
# The definitions, float64 numpy on [B, C, H, W] arrays


def window_mean(a):
    """Mean over the 3x3 window of every pixel of the reflection-padded a."""
    p = np.pad(a, ((0, 0), (0, 0), (1, 1), (1, 1)), mode="reflect")
    H, W = a.shape[2], a.shape[3]
    s = np.zeros_like(a)
    for dy in range(3):
        for dx in range(3):
            s += p[:, :, dy:dy + H, dx:dx + W]
    return s / 9.0


def ssim_error(x, y):
    mx, my = window_mean(x), window_mean(y)
    vx = window_mean(x * x) - mx * mx
    vy = window_mean(y * y) - my * my
    cxy = window_mean(x * y) - mx * my
    s = ((2 * mx * my + C1) * (2 * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2))
    return np.clip((1 - s) / 2, 0, 1)


def ssim_error_monodepth2(x, y):
    """Monodepth2's layers.SSIM verbatim in torch (ReflectionPad2d(1), AvgPool2d(3, 1)):
    a second form of the same definition, to check the numpy one above."""
    pad, pool = torch.nn.ReflectionPad2d(1), torch.nn.AvgPool2d(3, 1)
    x, y = pad(torch.from_numpy(x)), pad(torch.from_numpy(y))
    mu_x, mu_y = pool(x), pool(y)
    sigma_x = pool(x ** 2) - mu_x ** 2
    sigma_y = pool(y ** 2) - mu_y ** 2
    sigma_xy = pool(x * y) - mu_x * mu_y
    n = (2 * mu_x * mu_y + C1) * (2 * sigma_xy + C2)
    d = (mu_x ** 2 + mu_y ** 2 + C1) * (sigma_x + sigma_y + C2)
    return torch.clamp((1 - n / d) / 2, 0, 1).numpy()


def reprojection(pred, target):
    l1 = np.abs(target - pred).mean(1, keepdims=True)
    s = ssim_error(pred, target).mean(1, keepdims=True)
    return SSIM_WEIGHT * s + (1 - SSIM_WEIGHT) * l1


def photometric(target, warped, sources):
    """(min_error, warped minimum, identity or None, automask)."""
    rep = np.concatenate([reprojection(w, target) for w in warped], 1).min(1, keepdims=True)
    if not sources:
        return rep, rep, None, np.ones_like(rep)
    ident = np.concatenate([reprojection(s, target) for s in sources], 1).min(1, keepdims=True)
    ident = ident + IDENTITY_TIE_BREAK
    # Identity first: on an exact tie the identity wins (the first minimum).
    automask = (rep < ident).astype(np.float64)
    return np.minimum(ident, rep), rep, ident, automask


def smoothness(disp, image):
    d = disp / (disp.mean(axis=(2, 3), keepdims=True) + 1e-7)
    gdx = np.abs(d[:, :, :, :-1] - d[:, :, :, 1:])
    gdy = np.abs(d[:, :, :-1, :] - d[:, :, 1:, :])
    gix = np.abs(image[:, :, :, :-1] - image[:, :, :, 1:]).mean(1, keepdims=True)
    giy = np.abs(image[:, :, :-1, :] - image[:, :, 1:, :]).mean(1, keepdims=True)
    return (gdx * np.exp(-gix)).mean() + (gdy * np.exp(-giy)).mean()


def box_mean(a, f):
    """f x f block means (an area resize by 1/f when f divides the size)."""
    B, C, H, W = a.shape
    assert H % f == 0 and W % f == 0, (a.shape, f)
    return a.reshape(B, C, H // f, f, W // f, f).mean(axis=(3, 5))


# --------------------------------------------------------------------------
# Random cases

CASES = [
    dict(B=1, H=8, W=10, S=1, h=5, w=7),
    dict(B=2, H=13, W=17, S=2, h=9, w=11),
    dict(B=1, H=31, W=45, S=3, h=16, w=23),
    dict(B=2, H=24, W=80, S=2, h=12, w=40),
    dict(B=1, H=3, W=4, S=2, h=2, w=3),  # the smallest a 3x3 reflection pad allows
]


def make_case(c, rng):
    B, H, W, S = c["B"], c["H"], c["W"], c["S"]
    f32 = np.float32
    target = rng.random((B, 3, H, W)).astype(f32)

    def near_target():
        # A per-pixel mix of the target and noise: some pixels close to it, some far.
        a = rng.random((B, 1, H, W)) ** 2
        return (a * target + (1 - a) * rng.random((B, 3, H, W))).astype(f32)

    warped = [near_target() for _ in range(S)]
    sources = [near_target() for _ in range(S)]
    disp = (0.01 + rng.random((B, 1, c["h"], c["w"]))).astype(f32)
    image = rng.random((B, 3, c["h"], c["w"])).astype(f32)

    d = lambda a: a.astype(np.float64)  # noqa: E731
    t64, w64, s64 = d(target), [d(w) for w in warped], [d(s) for s in sources]
    min_error, rep, ident, automask = photometric(t64, w64, s64)
    gap = np.abs(ssim_error(w64[0], t64) - ssim_error_monodepth2(w64[0], t64)).max()
    assert gap < 1e-12, "the two SSIM forms differ by %g" % gap
    res = OrderedDict()
    res["target"] = target
    res["warped"] = np.stack(warped)
    res["sources"] = np.stack(sources)
    res["disp"] = disp
    res["image"] = image
    res["ssim"] = ssim_error(w64[0], t64).astype(f32)
    res["reprojection"] = np.stack([reprojection(w, t64) for w in w64]).astype(f32)
    res["identity"] = ident.astype(f32)
    res["min_error"] = min_error.astype(f32)
    res["automask"] = automask.astype(f32)
    res["margin"] = np.abs(ident - rep).astype(f32)
    res["loss"] = np.array([min_error.mean()], f32)
    res["loss_nomask"] = np.array([rep.mean()], f32)
    res["smoothness"] = np.array([smoothness(d(disp), d(image))], f32)
    return res, automask.mean()


def write_cases(out, seed):
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(seed)
    tensors = OrderedDict()
    for n, c in enumerate(CASES):
        res, kept = make_case(c, rng)
        for k, v in res.items():
            tensors["case%d.%s" % (n, k)] = v
        print("case%d: B=%d %dx%d, %d sources, smoothness at %dx%d: loss %.6f, "
              "%.0f%% of pixels kept by auto-masking, smoothness %.6f"
              % (n, c["B"], c["H"], c["W"], c["S"], c["h"], c["w"], res["loss"][0],
                 100 * kept, res["smoothness"][0]))
    path = os.path.join(out, "cases.rcvc")
    rcvc_checkpoint.write_checkpoint(
        path, OrderedDict([("format", "rcvc-reference"), ("cases", len(CASES))]), tensors)
    print("wrote", path)


# --------------------------------------------------------------------------
# The multi-scale objective (Monodepth2's compute_losses, monocular, no stereo)


def warp(source, depth, K, T):
    """Monodepth2's BackprojectDepth + Project3D + grid_sample, float64 torch."""
    B, _, H, W = depth.shape
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64),
                            torch.arange(W, dtype=torch.float64), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(H * W, dtype=torch.float64)])
    inv_K = torch.linalg.inv(K)
    cam = depth.reshape(B, 1, -1) * (inv_K[:, :3, :3] @ pix)
    cam = torch.cat([cam, torch.ones(B, 1, H * W, dtype=torch.float64)], 1)
    P = (K @ T)[:, :3, :]
    p = P @ cam
    uv = p[:, :2] / (p[:, 2:3] + 1e-7)
    uv = uv.view(B, 2, H, W).permute(0, 2, 3, 1)
    uv = torch.stack([uv[..., 0] / (W - 1), uv[..., 1] / (H - 1)], -1)
    grid = (uv - 0.5) * 2
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border",
                         align_corners=True)


def objective(inp):
    t = lambda k: torch.from_numpy(inp[k].astype(np.float64))  # noqa: E731
    target = t("image_0")
    src = {-1: t("image_m1"), 1: t("image_p1")}
    T = {-1: t("T_m1"), 1: t("T_p1")}
    K = t("K")
    min_depth, max_depth = float(inp["min_depth"][0]), float(inp["max_depth"][0])
    alpha = float(inp["alpha"][0])
    H, W = target.shape[2], target.shape[3]
    scales = [s for s in range(8) if "disp_%d" % s in inp]
    np_target = target.numpy()
    np_sources = [src[f].numpy() for f in (-1, 1)]
    ph_sum, sm_sum, total_sum = 0.0, 0.0, 0.0
    out = OrderedDict()
    for s in scales:
        disp = t("disp_%d" % s)
        d_full = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
        min_disp, max_disp = 1 / max_depth, 1 / min_depth
        depth = 1 / (min_disp + (max_disp - min_disp) * d_full)
        warped = [warp(src[f], depth, K, T[f]).numpy() for f in (-1, 1)]
        min_error, _, _, automask = photometric(np_target, warped, np_sources)
        ph = min_error.mean()
        sm = smoothness(disp.numpy(), box_mean(np_target, 2 ** s)) / 2 ** s
        ph_sum += ph
        sm_sum += sm
        total_sum += ph + alpha * sm
        print("scale %d: photometric %.7f, smoothness / 2^s %.7f, %.1f%% kept"
              % (s, ph, sm, 100 * automask.mean()))
        if s == 0:
            out["error_map"] = min_error.astype(np.float32)
            out["automask"] = automask.astype(np.float32)
    n = len(scales)
    out["photometric"] = np.array([ph_sum / n], np.float32)
    out["smoothness"] = np.array([sm_sum / n], np.float32)
    out["total"] = np.array([total_sum / n], np.float32)
    print("photometric %.7f smoothness %.7f total %.7f over %d scales"
          % (ph_sum / n, sm_sum / n, total_sum / n, n))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory (cases) or file (objective)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objective", help="inputs written by the C++ test")
    args = ap.parse_args()
    if args.objective:
        _, inp = rcvc_checkpoint.read_checkpoint(args.objective)
        rcvc_checkpoint.write_checkpoint(
            args.out, OrderedDict([("format", "rcvc-reference")]), objective(inp))
        print("wrote", args.out)
    else:
        write_cases(args.out, args.seed)


if __name__ == "__main__":
    main()
