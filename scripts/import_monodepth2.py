#!/usr/bin/python3
"""Convert a Monodepth2 model folder to an rcvc checkpoint (.rcvc).

    /usr/bin/python3 scripts/import_monodepth2.py MODEL_DIR -o OUT.rcvc \
        [--trained-on TEXT] [--fp16] [--num-layers {18,34,50}]

MODEL_DIR holds Monodepth2's ``encoder.pth`` and ``depth.pth`` (required) and
``pose_encoder.pth`` + ``pose.pth`` (optional, both or neither).  Every file
is checked key by key and shape by shape against the Monodepth2 architecture
(``scripts/monodepth2_arch.py``); the ImageNet classifier ``encoder.fc.*`` is
dropped.  The output follows ``docs/checkpoint_format.md``: tensors
``encoder.<key>``, ``depth.<key>``, ``pose_encoder.<key>``, ``pose.<key>``
and a model card (num_layers, height, width, min/max depth, metric,
depth_scale, trained_on, source).

Errors are printed as ``import_monodepth2: error: <file>: <what>`` and exit
with status 2.
"""

import argparse
import os
import pickle
import sys
from collections import OrderedDict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

PROG = "import_monodepth2"
MIN_DEPTH = 0.1
MAX_DEPTH = 100
STEREO_DEPTH_SCALE = 5.4  # Monodepth2's STEREO_SCALE_FACTOR (0.54 m baseline / 0.1)
COMPONENTS = ("encoder", "depth", "pose_encoder", "pose")
FILES = {c: c + ".pth" for c in COMPONENTS}
ENCODER_EXTRAS = ("height", "width", "use_stereo")
FC_PREFIX = "encoder.fc."
MAX_LISTED = 10


class ImportError_(Exception):
    """A user-facing error: ``file``: ``what``."""

    def __init__(self, file, what):
        super().__init__("%s: %s" % (file, what))


def fail(file, what):
    raise ImportError_(file, what)


def note(msg):
    print("%s: note: %s" % (PROG, msg), file=sys.stderr)


def _list(items):
    items = list(items)
    shown = ", ".join(items[:MAX_LISTED])
    if len(items) > MAX_LISTED:
        shown += ", ... (%d more)" % (len(items) - MAX_LISTED)
    return shown


def load_state_dict(torch, path):
    """torch.load a state dict onto the CPU, with errors naming the file."""
    if not os.path.exists(path):
        fail(path, "missing file")
    if not os.path.isfile(path):
        fail(path, "not a regular file")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        fail(path, "cannot open: %s" % e.strerror)
    if not head:
        fail(path, "empty file")
    # torch.save writes a zip archive (PyTorch >= 1.6) or a pickle (older).
    if not (head.startswith(b"PK\x03\x04") or head.startswith(b"\x80")):
        fail(path, "not a torch checkpoint (neither a zip archive nor a pickle; "
                   "starts with %r)" % head)
    try:
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except TypeError as e:  # torch without weights_only
            if "weights_only" not in str(e):
                raise
            obj = torch.load(path, map_location="cpu")
    except pickle.UnpicklingError as e:
        msg = str(e)
        if "WeightsUnpickler error:" in msg:  # from the safe loader
            msg = msg.split("WeightsUnpickler error:", 1)[1].strip()
            if msg.startswith("Unsupported"):
                fail(path, "holds objects other than tensors and plain values, "
                           "so it is not a state dict (%s); save "
                           "model.state_dict() instead" % msg)
        fail(path, "cannot be unpickled (truncated or corrupt?): %s"
             % (msg.splitlines()[0] if msg else type(e).__name__))
    except Exception as e:  # zip errors, EOF, bad magic number, ...
        msg = str(e).splitlines()[0] if str(e) else ""
        fail(path, "cannot be read as a torch checkpoint (truncated or "
                   "corrupt?): %s%s" % (type(e).__name__, ": " + msg if msg else ""))
    if not isinstance(obj, dict):
        fail(path, "expected a state dict (dict of tensors), got %s"
             % type(obj).__name__)
    return obj


def infer_num_layers(sd):
    if "encoder.layer1.0.conv3.weight" in sd:
        return 50
    if "encoder.layer3.5.conv1.weight" in sd:
        return 34
    return 18


def expected_networks(num_layers):
    import monodepth2_arch as arch
    nets = OrderedDict()
    nets["encoder"] = arch.ResnetEncoder(num_layers, 1)
    nets["depth"] = arch.DepthDecoder(nets["encoder"].num_ch_enc, range(4))
    nets["pose_encoder"] = arch.ResnetEncoder(num_layers, 2)
    nets["pose"] = arch.PoseDecoder(nets["pose_encoder"].num_ch_enc,
                                    num_input_features=1,
                                    num_frames_to_predict_for=2)
    return nets


def check_against(torch, path, sd, net, component, num_layers):
    """Validate ``sd`` against ``net``; return (ordered tensors, param names)."""
    expected = OrderedDict((k, v) for k, v in net.state_dict().items()
                           if not (component in ("encoder", "pose_encoder")
                                   and k.startswith(FC_PREFIX)))
    params = {k for k, _ in net.named_parameters()}
    for k, v in sd.items():
        if not isinstance(k, str):
            fail(path, "key %r is not a string" % (k,))
        if not torch.is_tensor(v):
            fail(path, "'%s' is a %s, not a tensor" % (k, type(v).__name__))
    missing = [k for k in expected if k not in sd]
    unexpected = [k for k in sd if k not in expected]
    # Checkpoints from PyTorch < 0.4.1 lack the BN batch counters; they are
    # never used at inference, so fill them in rather than refuse the file.
    if missing and all(k.endswith(".num_batches_tracked") for k in missing) \
            and not unexpected:
        note("%s: %d num_batches_tracked entries missing (old PyTorch); "
             "storing 0" % (path, len(missing)))
        sd = dict(sd)
        for k in missing:
            sd[k] = torch.zeros((), dtype=torch.int64)
        missing = []
    if missing or unexpected:
        parts = []
        if missing:
            parts.append("%d missing keys: %s" % (len(missing), _list(missing)))
        if unexpected:
            parts.append("%d unexpected keys: %s" % (len(unexpected), _list(unexpected)))
        fail(path, "does not match Monodepth2's %s for ResNet-%d (%s)%s"
             % (component, num_layers, "; ".join(parts),
                "; is --num-layers right?" if component.endswith("encoder") or
                component == "pose" else ""))
    bad = []
    for k, ref in expected.items():
        got = tuple(sd[k].shape)
        if got != tuple(ref.shape):
            bad.append("'%s': expected %s, got %s" % (k, list(ref.shape), list(got)))
    if bad:
        fail(path, "shape mismatch for ResNet-%d %s (%d tensors): %s"
             % (num_layers, component, len(bad), _list(bad)))
    out = OrderedDict()
    for k, ref in expected.items():
        t = sd[k].detach().cpu()
        if ref.is_floating_point():
            if not t.is_floating_point():
                fail(path, "'%s' has dtype %s, expected a floating-point tensor"
                     % (k, t.dtype))
            t = t.to(torch.float32)
            if not bool(torch.isfinite(t).all()):
                fail(path, "'%s' holds NaN or infinite values" % k)
        else:
            if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
                fail(path, "'%s' has dtype %s, expected an integer tensor"
                     % (k, t.dtype))
            t = t.to(torch.int64)
        out[k] = t
    return out, params


def convert(args):
    import numpy as np
    import torch
    import rcvc_checkpoint

    model_dir = args.model_dir
    if not os.path.isdir(model_dir):
        fail(model_dir, "not a directory" if os.path.exists(model_dir)
             else "no such directory")
    paths = {c: os.path.join(model_dir, FILES[c]) for c in COMPONENTS}
    have_pose = [os.path.exists(paths[c]) for c in ("pose_encoder", "pose")]
    if any(have_pose) and not all(have_pose):
        missing = paths["pose_encoder"] if not have_pose[0] else paths["pose"]
        other = paths["pose"] if not have_pose[0] else paths["pose_encoder"]
        fail(missing, "missing file (the pose network needs both "
                      "pose_encoder.pth and pose.pth; %s is present)"
             % os.path.basename(other))
    components = list(COMPONENTS) if all(have_pose) else ["encoder", "depth"]

    # Load everything first so that file errors come before shape errors.
    dicts = OrderedDict((c, load_state_dict(torch, paths[c])) for c in components)

    enc = dict(dicts["encoder"])
    extras = {k: enc.pop(k) for k in ENCODER_EXTRAS if k in enc}
    for k in ("height", "width"):
        if k not in extras:
            fail(paths["encoder"], "no '%s' entry: Monodepth2 stores the training "
                                   "resolution (height, width) in encoder.pth" % k)
    size = {}
    for k in ("height", "width"):
        v = extras[k]
        if torch.is_tensor(v) and v.numel() == 1:
            v = v.item()
        integral = (isinstance(v, (int, np.integer))
                    or (isinstance(v, float) and v.is_integer()))
        if isinstance(v, bool) or not integral:
            fail(paths["encoder"], "'%s' is %r, expected an integer" % (k, v))
        v = int(v)
        if v <= 0 or v % 32:
            fail(paths["encoder"], "'%s' is %d; it must be a positive multiple "
                                   "of 32" % (k, v))
        size[k] = v
    use_stereo = extras.get("use_stereo")
    if use_stereo is None:
        note("%s: no 'use_stereo' entry; assuming a monocular (relative-scale) "
             "model" % paths["encoder"])
        use_stereo = False
    if torch.is_tensor(use_stereo):
        use_stereo = use_stereo.item()
    use_stereo = bool(use_stereo)
    dicts["encoder"] = enc
    for c in ("encoder", "pose_encoder"):
        if c in dicts:
            dicts[c] = OrderedDict((k, v) for k, v in dicts[c].items()
                                   if not (isinstance(k, str) and k.startswith(FC_PREFIX)))

    if args.num_layers is not None:
        num_layers = args.num_layers
    else:
        num_layers = infer_num_layers(dicts["encoder"])
    nets = expected_networks(num_layers)

    tensors = OrderedDict()
    n_params = 0
    n_values = 0
    for c, sd in dicts.items():
        checked, params = check_against(torch, paths[c], sd, nets[c], c, num_layers)
        for k, t in checked.items():
            a = t.numpy()
            if args.fp16 and a.dtype == np.float32:
                with np.errstate(over="ignore"):
                    h = a.astype(np.float16)
                if not np.isfinite(h).all():
                    fail(paths[c], "'%s' has values beyond float16 range "
                                   "(max |x| %.4g); convert without --fp16"
                         % (k, float(np.abs(a).max())))
                a = h
            tensors["%s.%s" % (c, k)] = a
            if a.dtype != np.int64:
                n_values += a.size
                if k in params:
                    n_params += a.size

    trained_on = args.trained_on
    if trained_on is None:
        name = os.path.basename(os.path.normpath(os.path.abspath(model_dir)))
        trained_on = "monodepth2 checkpoint %s" % name
    trained_on = " ".join(trained_on.split())  # one line for the card
    card = OrderedDict([
        ("format", "rcvc-checkpoint"),
        ("num_layers", num_layers),
        ("height", size["height"]),
        ("width", size["width"]),
        ("min_depth", MIN_DEPTH),
        ("max_depth", MAX_DEPTH),
        ("metric", use_stereo),
        ("depth_scale", STEREO_DEPTH_SCALE if use_stereo else 1),
        ("trained_on", trained_on),
        ("source", "monodepth2-import"),
    ])
    out_dir = os.path.dirname(os.path.abspath(args.output)) or "."
    if not os.path.isdir(out_dir):
        fail(args.output, "output folder %s does not exist" % out_dir)
    try:
        rcvc_checkpoint.write_checkpoint(args.output, card, tensors)
    except (OSError, ValueError) as e:
        fail(args.output, "cannot write: %s" % e)

    print("%s: wrote %s: %d tensors, %d parameters (%d values with BN statistics), "
          "ResNet-%d %dx%d, %s, %s, %s"
          % (PROG, args.output, len(tensors), n_params, n_values, num_layers,
             size["width"], size["height"],
             "stereo (metric, depth_scale %g)" % STEREO_DEPTH_SCALE if use_stereo
             else "monocular (relative scale)",
             "depth + pose" if "pose" in dicts else "depth only",
             "float16" if args.fp16 else "float32"))


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Convert a Monodepth2 model folder (encoder.pth, depth.pth "
                    "and optionally pose_encoder.pth + pose.pth) to an rcvc "
                    "checkpoint (.rcvc, see docs/checkpoint_format.md).")
    ap.add_argument("model_dir", metavar="MODEL_DIR",
                    help="folder with Monodepth2's encoder.pth and depth.pth "
                         "(and optionally pose_encoder.pth + pose.pth)")
    ap.add_argument("-o", "--output", required=True, metavar="OUT.rcvc",
                    help="checkpoint to write (atomically replaced)")
    ap.add_argument("--trained-on", metavar="TEXT", default=None,
                    help="model card 'trained_on' text (default: "
                         "'monodepth2 checkpoint <MODEL_DIR name>')")
    ap.add_argument("--fp16", action="store_true",
                    help="store floating-point tensors as float16 (BN counters "
                         "stay int64)")
    ap.add_argument("--num-layers", type=int, choices=(18, 34, 50), default=None,
                    help="ResNet depth of the encoders (default: inferred from "
                         "encoder.pth)")
    args = ap.parse_args(argv)
    try:
        convert(args)
    except ImportError_ as e:
        print("%s: error: %s" % (PROG, e), file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
