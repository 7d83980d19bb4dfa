#!/usr/bin/python3
"""A PNG of scripts/adaptation_curve.sh's CSV: kitti_object abs_rel (median-scaled, solid;
in metres, dashed) against seconds of driving seen, one colour per clip.

    /usr/bin/python3 scripts/plot_curve.py docs/adaptation/curve_NAME.csv OUT.png
"""
import csv
import os
import sys

from PIL import Image, ImageDraw

COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189)]


def main(src, out):
    rows = list(csv.DictReader(open(src)))
    clips = []
    for r in rows:
        if r["clip"] not in clips:
            clips.append(r["clip"])
    xs = [float(r["driving_s"]) for r in rows]
    ys = [float(r[k]) for r in rows for k in ("abs_rel_median_scaled", "abs_rel_metres")]
    W, H, L, R, T, B = 760, 420, 70, 150, 30, 50
    x1 = max(xs) or 1.0
    y0, y1 = min(ys) * 0.95, max(ys) * 1.05
    img = Image.new("RGB", (W, H), "white")
    d = ImageDraw.Draw(img)
    px = lambda x: L + (W - L - R) * x / x1
    py = lambda y: H - B - (H - T - B) * (y - y0) / (y1 - y0)
    d.rectangle([L, T, W - R, H - B], outline="black")
    for i in range(6):
        y = y0 + (y1 - y0) * i / 5
        d.line([L - 4, py(y), L, py(y)], fill="black")
        d.text((8, py(y) - 6), "%.3f" % y, fill="black")
        x = x1 * i / 5
        d.line([px(x), H - B, px(x), H - B + 4], fill="black")
        d.text((px(x) - 10, H - B + 8), "%.0f" % x, fill="black")
    d.text((L + 120, H - 20), "seconds of driving seen (10 Hz, the clip looped)", fill="black")
    d.text((L, 8), "kitti_object abs_rel: median-scaled (solid), metres (dashed)", fill="black")
    for c, clip in enumerate(clips):
        col = COLOURS[c % len(COLOURS)]
        pts = [(float(r["driving_s"]), r) for r in rows if r["clip"] == clip]
        for key, dashed in (("abs_rel_median_scaled", False), ("abs_rel_metres", True)):
            line = [(px(x), py(float(r[key]))) for x, r in pts]
            for a, b in zip(line, line[1:]):
                if dashed:  # every other tenth of the segment
                    for k in range(0, 10, 2):
                        d.line([(a[0] + (b[0] - a[0]) * k / 10, a[1] + (b[1] - a[1]) * k / 10),
                                (a[0] + (b[0] - a[0]) * (k + 1) / 10,
                                 a[1] + (b[1] - a[1]) * (k + 1) / 10)], fill=col, width=2)
                else:
                    d.line([a, b], fill=col, width=2)
            for p in line:
                d.ellipse([p[0] - 3, p[1] - 3, p[0] + 3, p[1] + 3], fill=col)
        d.text((W - R + 10, T + 20 * c), clip, fill=col)
    tmp = out + ".tmp.png"
    img.save(tmp)
    os.replace(tmp, out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
