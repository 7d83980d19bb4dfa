#!/usr/bin/python3
"""Reference cases of torchvision.ops.deform_conv2d for the C++ port.

    /usr/bin/python3 test/python/deform_conv_reference.py --out DIR [--seed 0]

Writes ``DIR/cases.rcvc`` (card ``format: rcvc-reference``, ``cases: N``) with,
for each case ``caseN``:

* inputs ``caseN.input`` [B,C,H,W], ``caseN.offset`` [B,2*G*kh*kw,Ho,Wo],
  ``caseN.weight`` [O,C,kh,kw], ``caseN.bias`` [O] (absent when the case has
  no bias), ``caseN.grad_output`` [B,O,Ho,Wo] (the upstream gradient);
* torchvision's results ``caseN.output`` and the gradients of
  ``sum(output * grad_output)`` w.r.t. the inputs: ``caseN.grad_input``,
  ``caseN.grad_offset``, ``caseN.grad_weight``, ``caseN.grad_bias`` (zeros [O]
  when there is no bias);
* int64 [1] ``caseN.stride``, ``caseN.padding``, ``caseN.dilation``,
  ``caseN.has_bias``, and float32 [1] ``caseN.outside_fraction`` (share of
  sample points outside (-1, H) x (-1, W)) and ``caseN.integer_fraction``
  (share of sample points with integer coordinates).

The inputs are drawn as float32 and the reference is computed in float64 from
those exact values, then rounded to float32 for the file: the saved results
are within float32 rounding (~6e-8 relative) of the exact values, so a C++
float32 implementation can be held to 1e-5 of each tensor's largest value (its
own float32 accumulation measured <= 3.8e-6 of that; in absolute terms the
weight gradient of the 64-channel 24x80 case, ~170 at most, differs by 5.5e-4).
"""

import argparse
import os
import sys
from collections import OrderedDict

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torchvision.ops  # noqa: E402

import rcvc_checkpoint  # noqa: E402

CASES = [
    # Many samples between pixels and outside the image.
    dict(B=2, C=16, O=8, H=9, W=9, G=8, kh=3, kw=3, stride=1, padding=1, dilation=1,
         std=2.0, integer=False, bias=True),
    # Integer offsets: samples on pixels, on the border lines -1 and H/W, where the
    # offset gradient is one-sided.
    dict(B=2, C=8, O=6, H=7, W=10, G=2, kh=3, kw=3, stride=1, padding=1, dilation=1,
         std=2.0, integer=True, bias=True),
    dict(B=2, C=24, O=5, H=11, W=13, G=2, kh=3, kw=3, stride=2, padding=2, dilation=2,
         std=1.5, integer=False, bias=True),
    dict(B=1, C=6, O=4, H=8, W=10, G=1, kh=3, kw=3, stride=1, padding=1, dilation=1,
         std=1.0, integer=False, bias=False),
    # Non-square kernel, no padding, offsets mostly far outside.
    dict(B=1, C=4, O=3, H=6, W=7, G=4, kh=2, kw=3, stride=1, padding=0, dilation=1,
         std=4.0, integer=False, bias=True),
    # A one-row image (grid_sample's normalisation divides by H - 1).
    dict(B=1, C=2, O=2, H=1, W=5, G=1, kh=3, kw=3, stride=1, padding=1, dilation=1,
         std=0.7, integer=False, bias=True),
    # OffsetNet's f_dc at 320x96: 64 channels in and out at 1/4 resolution (24x80), 8
    # groups; the weight gradient sums 2 * 24 * 80 products per entry.
    dict(B=2, C=64, O=64, H=24, W=80, G=8, kh=3, kw=3, stride=1, padding=1, dilation=1,
         std=1.0, integer=False, bias=True),
]


def out_size(n, k, stride, padding, dilation):
    return (n + 2 * padding - dilation * (k - 1) - 1) // stride + 1


def sample_points(c, offset):
    """Sample coordinates (py, px) as in torchvision, [B, G, kh, kw, Ho, Wo] each."""
    B, _, Ho, Wo = offset.shape
    off = offset.reshape(B, c["G"], c["kh"], c["kw"], 2, Ho, Wo)
    ys = np.arange(Ho) * c["stride"] - c["padding"]
    xs = np.arange(Wo) * c["stride"] - c["padding"]
    iy = np.arange(c["kh"]) * c["dilation"]
    jx = np.arange(c["kw"]) * c["dilation"]
    py = off[:, :, :, :, 0] + (iy[:, None, None, None] + ys[None, None, :, None])
    px = off[:, :, :, :, 1] + (jx[None, :, None, None] + xs[None, None, None, :])
    return py, px


def make_case(c, gen):
    Ho = out_size(c["H"], c["kh"], c["stride"], c["padding"], c["dilation"])
    Wo = out_size(c["W"], c["kw"], c["stride"], c["padding"], c["dilation"])
    f32 = dict(dtype=torch.float32, generator=gen)
    x = torch.randn(c["B"], c["C"], c["H"], c["W"], **f32)
    offset = torch.randn(c["B"], 2 * c["G"] * c["kh"] * c["kw"], Ho, Wo, **f32) * c["std"]
    if c["integer"]:
        offset = offset.round()
    fan_in = c["C"] * c["kh"] * c["kw"]
    weight = torch.randn(c["O"], c["C"], c["kh"], c["kw"], **f32) / fan_in ** 0.5
    bias = torch.randn(c["O"], **f32) if c["bias"] else None
    grad_output = torch.randn(c["B"], c["O"], Ho, Wo, **f32)

    # float64 from the float32 values: the reference is exact up to the final rounding.
    leaves = [t.double().requires_grad_() for t in (x, offset, weight)]
    b64 = bias.double().requires_grad_() if bias is not None else None
    out = torchvision.ops.deform_conv2d(leaves[0], leaves[1], leaves[2], b64,
                                        stride=c["stride"], padding=c["padding"],
                                        dilation=c["dilation"])
    assert out.shape == grad_output.shape, (out.shape, grad_output.shape)
    (out * grad_output.double()).sum().backward()

    py, px = sample_points(c, offset.numpy().astype(np.float64))
    outside = (py <= -1) | (py >= c["H"]) | (px <= -1) | (px >= c["W"])
    integer = (py == np.round(py)) & (px == np.round(px))
    if c["integer"]:
        on_line = ((py == -1) | (px == -1)).mean()
        assert on_line > 0, "integer case has no sample on the -1 border line"

    def f(t):
        return t.detach().float().numpy()

    res = OrderedDict()
    res["input"] = x.numpy()
    res["offset"] = offset.numpy()
    res["weight"] = weight.numpy()
    if bias is not None:
        res["bias"] = bias.numpy()
    res["grad_output"] = grad_output.numpy()
    res["output"] = f(out)
    res["grad_input"] = f(leaves[0].grad)
    res["grad_offset"] = f(leaves[1].grad)
    res["grad_weight"] = f(leaves[2].grad)
    res["grad_bias"] = f(b64.grad) if b64 is not None else np.zeros(c["O"], np.float32)
    for k in ("stride", "padding", "dilation"):
        res[k] = np.array([c[k]], np.int64)
    res["has_bias"] = np.array([int(c["bias"])], np.int64)
    res["outside_fraction"] = np.array([outside.mean()], np.float32)
    res["integer_fraction"] = np.array([integer.mean()], np.float32)
    return res, outside.mean(), integer.mean()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    gen = torch.Generator().manual_seed(args.seed)
    tensors = OrderedDict()
    for n, c in enumerate(CASES):
        res, outside, integer = make_case(c, gen)
        for k, v in res.items():
            tensors["case%d.%s" % (n, k)] = v
        print("case%d: B=%d C=%d O=%d %dx%d G=%d k=%dx%d stride %d pad %d dil %d bias %s: "
              "%.0f%% of samples outside, %.0f%% on integer points"
              % (n, c["B"], c["C"], c["O"], c["H"], c["W"], c["G"], c["kh"], c["kw"],
                 c["stride"], c["padding"], c["dilation"], c["bias"], 100 * outside,
                 100 * integer))
    path = os.path.join(args.out, "cases.rcvc")
    rcvc_checkpoint.write_checkpoint(
        path, OrderedDict([("format", "rcvc-reference"), ("cases", len(CASES)),
                           ("torch", torch.__version__),
                           ("torchvision", torchvision.__version__)]), tensors)
    print("wrote", path)


if __name__ == "__main__":
    main()
