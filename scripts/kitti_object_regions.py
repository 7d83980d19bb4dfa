#!/usr/bin/python3
"""Where a model's depth is wrong on the KITTI frames with LiDAR (../shared/data/real/kitti_object).

Runs rcvc_infer on each frame (depth at the image's size), projects the Velodyne scan into
the left colour camera with the frame's own calibration (P2 R0_rect Tr_velo_to_cam; an
implementation independent of rcvc_eval's) and prints, per frame, the median ratio of
predicted to LiDAR depth and abs_rel (no scaling) in the image's left, middle and right
thirds, split by LiDAR range (< 8 m, 8-20 m, > 20 m).

    /usr/bin/python3 scripts/kitti_object_regions.py models/default_metric.rcvc
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def calibration(path):
    cal = {}
    for line in open(path):
        if ":" not in line:
            continue
        key, values = line.split(":", 1)
        try:
            cal[key.strip()] = np.array([float(x) for x in values.split()])
        except ValueError:
            pass
    P2 = cal["P2"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = cal["R0_rect"].reshape(3, 3)
    Tr = np.vstack([cal["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    return P2 @ R0 @ Tr


def lidar_pixels(data, frame, width, height):
    """Pixel columns, rows and depths of the frame's LiDAR points inside the image (0.1-80 m)."""
    pts = np.fromfile(os.path.join(data, "velodyne", frame + ".bin"), dtype=np.float32)
    pts = pts.reshape(-1, 4)[:, :3]
    pts = pts[pts[:, 0] > 0]  # in front of the sensor
    cam = calibration(os.path.join(data, "calib", frame + ".txt")) @ np.vstack(
        [pts.T, np.ones(len(pts))])
    z = cam[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = cam[0] / z, cam[1] / z
    ok = (z > 0.1) & (z < 80) & (u >= 0) & (u < width - 1) & (v >= 0) & (v < height - 1)
    return u[ok].astype(int), v[ok].astype(int), z[ok]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model")
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data", "real",
                                                   "kitti_object"))
    ap.add_argument("--bin", default=os.path.join(ROOT, "build", "ws", "devel", "lib",
                                                  "rcvc_depth"))
    a = ap.parse_args()
    frames = sorted(f[:-4] for f in os.listdir(os.path.join(a.data, "image_2")) if f.endswith(".png"))
    with tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
        subprocess.run([os.path.join(a.bin, "rcvc_infer"), "--model", a.model, "--out", out,
                        "--threads", "2"] + [os.path.join(a.data, "image_2", f + ".png")
                                              for f in frames],
                       check=True, stdout=subprocess.DEVNULL, env=env)
        print("| frame | region | LiDAR range | points | LiDAR median (m) | predicted median (m) "
              "| median ratio | abs_rel |")
        print("|---|---|---|---|---|---|---|---|")
        for f in frames:
            depth = np.asarray(Image.open(os.path.join(out, f + "_depth.png"))).astype(float) / 256
            h, w = depth.shape
            u, v, z = lidar_pixels(a.data, f, w, h)
            pred = depth[v, u]
            thirds = [("left", u < w / 3), ("middle", (u >= w / 3) & (u < 2 * w / 3)),
                      ("right", u >= 2 * w / 3)]
            for name, side in thirds:
                for label, lo, hi in [("< 8 m", 0, 8), ("8-20 m", 8, 20), ("> 20 m", 20, 80)]:
                    m = side & (z >= lo) & (z < hi)
                    if m.sum() < 20:
                        continue
                    print("| %s | %s | %s | %d | %.1f | %.1f | %.2f | %.2f |" % (
                        f, name, label, m.sum(), np.median(z[m]), np.median(pred[m]),
                        np.median(pred[m] / z[m]), np.mean(np.abs(pred[m] - z[m]) / z[m])))
            print("| %s | all | | %d | %.1f | %.1f | %.2f | %.3f |" % (
                f, len(z), np.median(z), np.median(pred), np.median(pred / z),
                np.mean(np.abs(pred - z) / z)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
