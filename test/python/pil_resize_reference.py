#!/usr/bin/python3
"""Pillow's own LANCZOS resizes, and Monodepth2's test_simple, for the C++ tests.

    /usr/bin/python3 test/python/pil_resize_reference.py --out DIR [--data ROOT]
    /usr/bin/python3 test/python/pil_resize_reference.py --test-simple MODEL_DIR \
        --image IMAGE --out OUT.rcvc

Nothing of the C++ code is used: the resizes are Pillow's
(``Image.resize((w, h), Image.LANCZOS)``, the installed Pillow, 9.4 on Debian).

First form (``--out DIR``): resize cases for ``test_core_pil_resize``. Each case
``NAME`` is an input ``DIR/INPUT.in.png`` (the exact 8-bit image Pillow resized,
mode "L" or "RGB", written losslessly so that no decoder difference enters the
comparison) and ``DIR/NAME.out.png`` (Pillow's result); ``DIR/cases.txt`` has
one line ``NAME INPUT WIDTH HEIGHT MODE SET`` per case (SET: ``synthetic`` or
``real``). Synthetic cases (seeded noise, hard 0/255 edges that make the
kernel's lobes overshoot and clip, tiny sizes, an unchanged size) are always
written; with ``--data ROOT``
(``../shared/data/real``) also the real KITTI frames (colour and grey) down to
640x192, 320x96 and 333x101, only one axis changed, the Monodepth2 sample image
(its JPEG decoded by Pillow) up and down, and a crop scaled up.

Second form (``--test-simple``): Monodepth2's ``test_simple.py`` steps on one
image with the Monodepth2 networks of ``scripts/monodepth2_arch.py`` and the
weights in MODEL_DIR (``encoder.pth``, ``depth.pth`` in Monodepth2's format,
e.g. from ``test/python/monodepth2_reference.py``): ``PIL.Image.open(IMAGE)
.convert("RGB")``, ``resize((feed_width, feed_height), LANCZOS)``, torchvision's
``ToTensor`` (uint8 / 255), encoder + decoder, ``disp_0`` bilinearly
interpolated (``align_corners=False``) back to the image size and
``disp_to_depth(., 0.1, 100)``. OUT (card ``format: rcvc-reference``) gets
float32 ``input`` [1,3,h,w] (the network input), ``disp`` [1,1,h,w] (model
size), ``disp_resized`` and ``depth`` [1,1,H,W] (image size) and
``depth_model_size`` [1,1,h,w] (``disp_to_depth`` of ``disp``, what
test_simple saves).
"""

import argparse
import os
import sys
from collections import OrderedDict

import numpy as np
from PIL import Image

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

LANCZOS = Image.Resampling.LANCZOS if hasattr(Image, "Resampling") else Image.LANCZOS


def synthetic_images(rng):
    """name -> (PIL image): noise, hard edges, tiny images."""
    ims = OrderedDict()
    ims["noise_rgb"] = Image.fromarray(rng.integers(0, 256, (61, 97, 3), dtype=np.uint8), "RGB")
    ims["noise_l"] = Image.fromarray(rng.integers(0, 256, (150, 211), dtype=np.uint8), "L")
    # 0/255 blocks of random sizes: the Lanczos lobes overshoot both ends and clip.
    blocks = np.zeros((150, 200), np.uint8)
    y = 0
    while y < 150:
        h = int(rng.integers(1, 9))
        x = 0
        while x < 200:
            w = int(rng.integers(1, 9))
            blocks[y:y + h, x:x + w] = 255 * int(rng.integers(0, 2))
            x += w
        y += h
    ims["edges_l"] = Image.fromarray(blocks, "L")
    ims["edges_rgb"] = Image.fromarray(
        np.stack([blocks, 255 - blocks, np.roll(blocks, 3, axis=1)], axis=2), "RGB")
    ims["tiny_rgb"] = Image.fromarray(rng.integers(0, 256, (2, 3, 3), dtype=np.uint8), "RGB")
    ims["one_l"] = Image.fromarray(np.array([[200]], np.uint8), "L")
    return ims


SYNTHETIC_CASES = [  # (image, width, height)
    ("noise_rgb", 333, 101), ("noise_rgb", 40, 23), ("noise_rgb", 97, 30),
    ("noise_rgb", 250, 61), ("noise_l", 640, 192), ("noise_l", 61, 37),
    ("edges_l", 61, 37), ("edges_l", 640, 192), ("edges_l", 333, 101),
    ("edges_rgb", 320, 96), ("edges_rgb", 67, 211), ("tiny_rgb", 7, 5),
    ("tiny_rgb", 1, 1), ("one_l", 5, 3), ("noise_rgb", 97, 61),
]


def real_images(root):
    """name -> PIL image of the shared real data (as test_simple opens them)."""
    ims = OrderedDict()
    obj = os.path.join(root, "kitti_object", "image_2")
    for i in range(3):
        ims["kitti%d_rgb" % i] = Image.open(os.path.join(obj, "%06d.png" % i)).convert("RGB")
    ims["odometry0_l"] = Image.open(
        os.path.join(root, "kitti_odometry_00", "image_0", "000000.png"))
    ims["odometry0_l"].load()
    if ims["odometry0_l"].mode != "L":
        raise SystemExit("pil_resize_reference: the odometry frame is not mode L")
    ims["sample_rgb"] = Image.open(
        os.path.join(root, "monodepth2_sample", "test_image.jpg")).convert("RGB")
    ims["crop_rgb"] = ims["kitti1_rgb"].crop((500, 100, 700, 180))  # 200 x 80
    ims["crop_l"] = ims["odometry0_l"].crop((600, 150, 713, 191))   # 113 x 41
    return ims


REAL_CASES = [
    ("kitti0_rgb", 640, 192), ("kitti0_rgb", 320, 96),
    ("kitti1_rgb", 640, 192), ("kitti1_rgb", 320, 96), ("kitti1_rgb", 333, 101),
    ("kitti1_rgb", 640, 375), ("kitti1_rgb", 1242, 192),
    ("kitti2_rgb", 640, 192), ("kitti2_rgb", 1024, 320),
    ("odometry0_l", 640, 192), ("odometry0_l", 320, 96), ("odometry0_l", 333, 101),
    ("sample_rgb", 640, 192), ("sample_rgb", 1024, 320), ("sample_rgb", 320, 96),
    ("crop_rgb", 640, 192), ("crop_l", 333, 101),
]


def write_cases(out, data):
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(0)
    sets = [("synthetic", synthetic_images(rng), SYNTHETIC_CASES)]
    if data:
        sets.append(("real", real_images(data), REAL_CASES))
    lines = []
    for kind, images, cases in sets:
        written = set()
        for name, w, h in cases:
            im = images[name]
            if name not in written:
                im.save(os.path.join(out, name + ".in.png"))
                written.add(name)
            case = "%s_%dx%d" % (name, w, h)
            im.resize((w, h), LANCZOS).save(os.path.join(out, case + ".out.png"))
            lines.append("%s %s %d %d %s %s\n" % (case, name, w, h, im.mode, kind))
    with open(os.path.join(out, "cases.txt"), "w") as f:
        f.write("".join(lines))
    print("pil_resize_reference: %d cases (Pillow %s) in %s"
          % (len(lines), Image.__version__, out))
    return 0


def test_simple(model_dir, image_path, out):
    import torch
    import torch.nn.functional as F
    from torchvision import transforms

    import monodepth2_arch as arch
    import rcvc_checkpoint

    torch.set_num_threads(2)
    loaded_dict_enc = torch.load(os.path.join(model_dir, "encoder.pth"), map_location="cpu")
    depth_dict = torch.load(os.path.join(model_dir, "depth.pth"), map_location="cpu")
    num_layers = 50 if any(".conv3." in k for k in loaded_dict_enc) else (
        34 if "encoder.layer1.2.conv1.weight" in loaded_dict_enc else 18)
    encoder = arch.ResnetEncoder(num_layers, 1)
    feed_height = loaded_dict_enc["height"]
    feed_width = loaded_dict_enc["width"]
    encoder.load_state_dict({k: v for k, v in loaded_dict_enc.items()
                             if k in encoder.state_dict()})
    decoder = arch.DepthDecoder(encoder.num_ch_enc, range(4))
    decoder.load_state_dict(depth_dict)
    encoder.eval()
    decoder.eval()

    with torch.no_grad():
        input_image = Image.open(image_path).convert("RGB")
        original_width, original_height = input_image.size
        input_image = input_image.resize((feed_width, feed_height), LANCZOS)
        input_image = transforms.ToTensor()(input_image).unsqueeze(0)
        outputs = decoder(encoder(input_image))
        disp = outputs[("disp", 0)]
        disp_resized = F.interpolate(disp, (original_height, original_width),
                                     mode="bilinear", align_corners=False)
        _, depth = arch.disp_to_depth(disp_resized, 0.1, 100)
        _, depth_model = arch.disp_to_depth(disp, 0.1, 100)

    tensors = OrderedDict([
        ("input", input_image), ("disp", disp), ("disp_resized", disp_resized),
        ("depth", depth), ("depth_model_size", depth_model)])
    tensors = OrderedDict((k, v.detach().float().contiguous().numpy())
                          for k, v in tensors.items())
    card = OrderedDict([("format", "rcvc-reference"), ("num_layers", num_layers),
                        ("height", int(feed_height)), ("width", int(feed_width)),
                        ("source", "test/python/pil_resize_reference.py --test-simple")])
    rcvc_checkpoint.write_checkpoint(out, card, tensors)
    print("pil_resize_reference: test_simple R%d %dx%d on %s (%dx%d): depth %.4g..%.4g; wrote %s"
          % (num_layers, feed_width, feed_height, image_path, original_width,
             original_height, float(depth.min()), float(depth.max()), out))
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True,
                    help="folder for the resize cases; with --test-simple the .rcvc to write")
    ap.add_argument("--data", help="the shared real data (../shared/data/real)")
    ap.add_argument("--test-simple", metavar="MODEL_DIR",
                    help="run Monodepth2's test_simple steps with these weights")
    ap.add_argument("--image", help="the image for --test-simple")
    args = ap.parse_args(argv)
    if args.test_simple:
        if not args.image:
            ap.error("--test-simple needs --image")
        return test_simple(args.test_simple, args.image, args.out)
    if args.data and not os.path.isdir(args.data):
        ap.error("--data %s: no such folder" % args.data)
    return write_cases(args.out, args.data)


if __name__ == "__main__":
    sys.exit(main())
