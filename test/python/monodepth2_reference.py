#!/usr/bin/python3
"""Make a Monodepth2 reference case for the C++ port.

    /usr/bin/python3 test/python/monodepth2_reference.py --out DIR \
        [--num-layers 18] [--height 192] [--width 640] [--seed 0] [--use-stereo]

Builds the depth encoder + decoder and the pose encoder (two input images) +
pose decoder of Monodepth2 (``scripts/monodepth2_arch.py``), gives them
deterministic random weights of realistic magnitude (seeded), and writes

* ``DIR/model/{encoder,depth,pose_encoder,pose}.pth``: Monodepth2's on-disk
  format (plain state dicts; ``encoder.pth`` also holds ``height``, ``width``
  and ``use_stereo``), loadable by ``scripts/import_monodepth2.py``;
* ``DIR/reference.rcvc`` (card ``format: rcvc-reference``), float32 tensors
  ``input`` [2,3,H,W], ``disp_0..disp_3`` [2,1,H/2^s,W/2^s], ``depth_0``
  (``disp_to_depth(disp_0, 0.1, 100)``), ``features_0..features_4`` (depth
  encoder outputs for ``input``), ``pose_input`` [1,6,H,W] (``input[0]`` and
  ``input[1]`` concatenated on channels), ``axisangle``, ``translation``
  [1,2,1,3];
* ``DIR/keys.txt``: every state-dict key of the four networks prefixed with
  its component (``encoder.``, ``depth.``, ``pose_encoder.``, ``pose.``), in
  state-dict order, without height/width/use_stereo, with the fc keys.

The architecture in the module is the reference; this script also checks
that the outputs are not saturated.
"""

import argparse
import math
import os
import sys
from collections import OrderedDict

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torchvision  # noqa: E402

import monodepth2_arch as arch  # noqa: E402
import rcvc_checkpoint  # noqa: E402

MIN_DEPTH = 0.1
MAX_DEPTH = 100.0


def randomise(module, generator, decoder):
    """Deterministic random weights of realistic magnitude.

    Convs: Kaiming normal (fan-in, ReLU gain); encoder convs have no bias,
    decoder biases ~N(0, 0.01); the disparity convs (sigmoid follows) get
    half the Kaiming std so the sigmoid is not pinned at 0 or 1.
    BN: weight ~U(0.5, 1.5), bias ~N(0, 0.1), running_mean ~N(0, 0.1),
    running_var ~U(0.5, 2.0), num_batches_tracked a random count; the last
    BN of each residual branch (bn2 of BasicBlock, bn3 of Bottleneck) gets
    weight ~U(0.2, 0.6) instead, as in trained ResNets, so the activations
    do not double at every block.  Linear (unused fc): N(0, 0.01).
    """
    g = generator
    last_bn = set()
    small_conv = set()
    for m in module.modules():
        if isinstance(m, torchvision.models.resnet.BasicBlock):
            last_bn.add(id(m.bn2))
        elif isinstance(m, torchvision.models.resnet.Bottleneck):
            last_bn.add(id(m.bn3))
    if isinstance(module, arch.DepthDecoder):
        small_conv = {id(module.convs[("dispconv", s)].conv) for s in module.scales}
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.Conv2d):
                fan_in = m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
                gain = 0.5 if id(m) in small_conv else 1.0
                m.weight.copy_(torch.randn(m.weight.shape, generator=g)
                               * (gain * math.sqrt(2.0 / fan_in)))
                if m.bias is not None:
                    m.bias.copy_(torch.randn(m.bias.shape, generator=g)
                                 * (0.01 if decoder else 0.1))
            elif isinstance(m, nn.BatchNorm2d):
                n = m.num_features
                if id(m) in last_bn:
                    m.weight.copy_(torch.rand(n, generator=g) * 0.4 + 0.2)
                else:
                    m.weight.copy_(torch.rand(n, generator=g) + 0.5)
                m.bias.copy_(torch.randn(n, generator=g) * 0.1)
                m.running_mean.copy_(torch.randn(n, generator=g) * 0.1)
                m.running_var.copy_(torch.rand(n, generator=g) * 1.5 + 0.5)
                m.num_batches_tracked.fill_(
                    int(torch.randint(1000, 100000, (1,), generator=g)))
            elif isinstance(m, nn.Linear):
                m.weight.copy_(torch.randn(m.weight.shape, generator=g) * 0.01)
                m.bias.copy_(torch.randn(m.bias.shape, generator=g) * 0.01)


def make_images(height, width, generator):
    """Two related frames [2,3,H,W] in [0,1]: smooth structure plus noise.

    Frame 1 is frame 0 shifted by a few pixels (camera motion), with its own
    noise.
    """
    g = generator
    pad = 8
    H, W = height, width + 2 * pad
    yy = torch.linspace(0, 1, H).view(H, 1).expand(H, W)
    xx = torch.linspace(0, 1, W).view(1, W).expand(H, W)
    base = torch.empty(3, H, W)
    for c in range(3):
        img = 0.55 - 0.25 * yy + 0.05 * c  # brighter sky at the top
        for _ in range(6):
            fx, fy = (torch.rand(2, generator=g) * 12 + 1).tolist()
            ph, amp = torch.rand(2, generator=g).tolist()
            img = img + 0.08 * (amp + 0.3) * torch.sin(
                2 * math.pi * (fx * xx + fy * yy + ph))
        base[c] = img
    # a few rectangles (objects with edges)
    for _ in range(5):
        y0 = int(torch.randint(0, H // 2, (1,), generator=g))
        x0 = int(torch.randint(0, W - W // 6, (1,), generator=g))
        h = int(torch.randint(H // 8, H // 2, (1,), generator=g))
        w = int(torch.randint(W // 20, W // 6, (1,), generator=g))
        base[:, y0:y0 + h, x0:x0 + w] = torch.rand(3, 1, 1, generator=g)
    frames = torch.stack([base[:, :, pad:pad + width],
                          base[:, :, pad + 5:pad + 5 + width]])
    frames = frames + 0.03 * torch.randn(frames.shape, generator=g)
    return frames.clamp(0.0, 1.0).contiguous()


def build(num_layers, seed):
    torch.manual_seed(seed)  # torchvision's own init; overwritten below
    nets = OrderedDict()
    nets["encoder"] = arch.ResnetEncoder(num_layers, 1)
    nets["depth"] = arch.DepthDecoder(nets["encoder"].num_ch_enc, range(4))
    nets["pose_encoder"] = arch.ResnetEncoder(num_layers, 2)
    nets["pose"] = arch.PoseDecoder(nets["pose_encoder"].num_ch_enc,
                                    num_input_features=1,
                                    num_frames_to_predict_for=2)
    for idx, (name, net) in enumerate(nets.items()):
        g = torch.Generator().manual_seed(seed * 1009 + idx)
        randomise(net, g, decoder=name in ("depth", "pose"))
        net.eval()
    return nets


def main(argv=None):
    ap = argparse.ArgumentParser(
        description="Make a Monodepth2 reference case (weights in Monodepth2's "
                    "format + reference outputs as .rcvc) for the C++ tests.")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--num-layers", type=int, default=18, choices=(18, 34, 50))
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--use-stereo", action="store_true",
                    help="mark the model as stereo-trained (encoder.pth use_stereo)")
    args = ap.parse_args(argv)
    if args.height <= 0 or args.width <= 0 or args.height % 32 or args.width % 32:
        ap.error("--height and --width must be positive multiples of 32")

    torch.set_num_threads(2)
    nets = build(args.num_layers, args.seed)

    model_dir = os.path.join(args.out, "model")
    os.makedirs(model_dir, exist_ok=True)
    keys = []
    for name, net in nets.items():
        sd = net.state_dict()
        keys += ["%s.%s" % (name, k) for k in sd]
        if name == "encoder":
            sd["height"] = args.height
            sd["width"] = args.width
            sd["use_stereo"] = bool(args.use_stereo)
        torch.save(sd, os.path.join(model_dir, name + ".pth"))
    with open(os.path.join(args.out, "keys.txt"), "w") as f:
        f.write("".join(k + "\n" for k in keys))

    g = torch.Generator().manual_seed(args.seed * 1009 + 77)
    images = make_images(args.height, args.width, g)
    pose_input = torch.cat([images[0:1], images[1:2]], 1)
    with torch.no_grad():
        features = nets["encoder"](images)
        outputs = nets["depth"](features)
        pose_features = [nets["pose_encoder"](pose_input)]
        axisangle, translation = nets["pose"](pose_features)
    _, depth0 = arch.disp_to_depth(outputs[("disp", 0)], MIN_DEPTH, MAX_DEPTH)

    # sanity: not saturated, varied
    d0 = outputs[("disp", 0)]
    std0 = float(d0.std())
    pinned = float(((d0 < 1e-3) | (d0 > 1 - 1e-3)).float().mean())
    problems = []
    if not std0 > 0.01:
        problems.append("disp_0 std %.4g <= 0.01" % std0)
    if pinned > 0.01:
        problems.append("%.1f%% of disp_0 pinned at 0 or 1" % (100 * pinned))
    for t, n in ((axisangle, "axisangle"), (translation, "translation")):
        if not float(t.abs().max()) > 1e-6:
            problems.append("%s is all zero" % n)
    allt = list(features) + [outputs[("disp", s)] for s in range(4)] + [
        depth0, axisangle, translation]
    if not all(bool(torch.isfinite(t).all()) for t in allt):
        problems.append("non-finite outputs")

    tensors = OrderedDict()
    tensors["input"] = images
    for s in range(4):
        tensors["disp_%d" % s] = outputs[("disp", s)]
    tensors["depth_0"] = depth0
    for i, f in enumerate(features):
        tensors["features_%d" % i] = f
    tensors["pose_input"] = pose_input
    tensors["axisangle"] = axisangle
    tensors["translation"] = translation
    tensors = OrderedDict((k, v.detach().float().contiguous().numpy())
                          for k, v in tensors.items())
    card = OrderedDict([
        ("format", "rcvc-reference"),
        ("num_layers", args.num_layers),
        ("height", args.height),
        ("width", args.width),
        ("seed", args.seed),
        ("use_stereo", bool(args.use_stereo)),
        ("min_depth", MIN_DEPTH),
        ("max_depth", 100),
        ("source", "test/python/monodepth2_reference.py"),
    ])
    ref = os.path.join(args.out, "reference.rcvc")
    rcvc_checkpoint.write_checkpoint(ref, card, tensors)

    print("monodepth2_reference: R%d %dx%d seed %d%s: disp_0 mean %.4f std %.4f "
          "(range %.4f..%.4f), features_4 std %.3g, translation %s; wrote %s, %s, %s"
          % (args.num_layers, args.width, args.height, args.seed,
             " stereo" if args.use_stereo else "", float(d0.mean()), std0,
             float(d0.min()), float(d0.max()), float(features[-1].std()),
             np.array2string(tensors["translation"].reshape(-1), precision=4),
             model_dir, ref, os.path.join(args.out, "keys.txt")))
    if problems:
        print("monodepth2_reference: error: " + "; ".join(problems), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
