#!/usr/bin/python3
"""Velodyne ground truth for KITTI object frames, as Monodepth2's generate_depth_map makes it.

    /usr/bin/python3 test/python/velodyne_reference.py --root DIR --out FILE ID [ID ...]

For each frame ID of a KITTI object folder (calib/ID.txt, velodyne/ID.bin,
image_2/ID.png for the size) writes the depth map ``depth_ID`` [H, W] float32
to FILE (card ``format: rcvc-reference``), computed in float64 numpy the way
Monodepth2's ``kitti_utils.generate_depth_map`` does, written here from its
published steps (it shares no code with the C++ under test):

* points with LiDAR x >= 0 (in front of the sensor);
* image coordinates from P2 @ R0_rect (4x4) @ Tr_velo_to_cam (4x4);
* u, v = round(x / z) - 1, round(y / z) - 1 (numpy's round, half to even);
* inside the image; the depth is the projected z; where several points fall on
  one pixel the smallest z wins; negative depths become 0.

The object frames' calibration names R0_rect and Tr_velo_to_cam where the raw
data's cam_to_cam / velo_to_cam files name R_rect_00 and R|T.
"""

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(_HERE, "..", "..", "scripts"))

import numpy as np  # noqa: E402

import rcvc_checkpoint  # noqa: E402


def read_calib(path):
    calib = {}
    with open(path) as f:
        for line in f:
            if ":" not in line:
                continue
            key, values = line.split(":", 1)
            values = values.split()
            if values:
                calib[key.strip()] = np.array([float(v) for v in values])
    return calib


def png_size(path):
    # Width and height from the IHDR chunk: no image library needed.
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("%s: not a PNG" % path)
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def depth_map(root, frame):
    c = read_calib(os.path.join(root, "calib", frame + ".txt"))
    P2 = c["P2"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = c["R0_rect"].reshape(3, 3)
    Tr = np.eye(4)
    Tr[:3, :] = c["Tr_velo_to_cam"].reshape(3, 4)
    P = P2 @ R0 @ Tr
    width, height = png_size(os.path.join(root, "image_2", frame + ".png"))

    velo = np.fromfile(os.path.join(root, "velodyne", frame + ".bin"), dtype=np.float32)
    velo = velo.reshape(-1, 4).astype(np.float64)
    velo = velo[velo[:, 0] >= 0, :]
    velo[:, 3] = 1.0
    im = (P @ velo.T).T
    im[:, :2] = im[:, :2] / im[:, 2][:, None]
    u = np.round(im[:, 0]) - 1
    v = np.round(im[:, 1]) - 1
    ok = (u >= 0) & (v >= 0) & (u < width) & (v < height)
    u, v, z = u[ok].astype(np.int64), v[ok].astype(np.int64), im[ok, 2]

    depth = np.zeros((height, width))
    depth[v, u] = z
    # Duplicates: the closest depth (Monodepth2 loops over repeated pixel indices).
    flat = v * width + u
    order = np.lexsort((z, flat))  # by pixel, then by depth
    first = np.ones(len(order), dtype=bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    nearest = order[first]
    depth[v[nearest], u[nearest]] = z[nearest]
    depth[depth < 0] = 0
    return depth.astype(np.float32)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("frames", nargs="+")
    a = ap.parse_args()
    tensors = {}
    for frame in a.frames:
        d = depth_map(a.root, frame)
        tensors["depth_" + frame] = d
        print("%s: %d pixels with depth, %.3f..%.3f m" % (frame, np.count_nonzero(d),
                                                        d[d > 0].min(), d.max()))
    rcvc_checkpoint.write_checkpoint(a.out, {"format": "rcvc-reference"}, tensors)


if __name__ == "__main__":
    main()
