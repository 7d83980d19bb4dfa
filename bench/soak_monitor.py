#!/usr/bin/env python3
"""Soak-test monitor (bench/soak.sh): counts camera frames in, depth frames and
consistency messages out, collects every WARN/ERROR/FATAL line from /rosout_agg, and
samples the nodelet manager's resident memory (VmRSS) every 5 s. The run starts after
the warm-up (and the first checkpoint); RSS at the start and at the end are the medians
of the samples in the run's first and last two minutes (a single sample catches a
hand-off's or a checkpoint's temporary buffers or not: +-100 MB). Exits 1 when the end
is 2 % or more above the start, or when no depth or consistency came out."""
import argparse
import statistics
import os
import sys
import time

import rospy
from rosgraph_msgs.msg import Log
from sensor_msgs.msg import Image
from rcvc_depth.msg import Consistency


def rss_kb(pid):
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def checkpoint_written(d):
    return not d or (os.path.isdir(d) and any(f.endswith(".rcvc") for f in os.listdir(d)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pid", type=int, required=True, help="nodelet manager process")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds before the start RSS")
    ap.add_argument("--checkpoint-dir", default="",
                    help="also wait for the first checkpoint here before the start RSS (the "
                    "first write's buffers stay in the process: steady state begins after it)")
    args = ap.parse_args(rospy.myargv()[1:])
    rospy.init_node("rcvc_soak_monitor")
    counts = {"in": 0, "depth": 0, "consistency": 0, "updates": 0, "rollbacks": 0}
    errors = []
    last = {"version": 0, "step": 0}

    def on_image(_):
        counts["in"] += 1

    def on_depth(_):
        counts["depth"] += 1

    def on_consistency(m):
        counts["consistency"] += 1
        counts["updates"] += int(m.updated)
        counts["rollbacks"] += int(m.rolled_back)
        last["version"] = m.weights_version
        last["step"] = m.step

    def on_log(m):
        if m.level >= Log.WARN and m.name != rospy.get_name():
            errors.append("%s %s: %s" % ({4: "WARN", 8: "ERROR", 16: "FATAL"}.get(m.level, m.level),
                                         m.name, m.msg))

    rospy.Subscriber("/camera/image_raw", Image, on_image, queue_size=50)
    rospy.Subscriber("/camera/depth/image", Image, on_depth, queue_size=50)
    rospy.Subscriber("/camera/adaptation/consistency", Consistency, on_consistency, queue_size=50)
    rospy.Subscriber("/rosout_agg", Log, on_log, queue_size=100)

    t0 = time.time()
    run = []  # (seconds since the start, RSS kB) after the warm-up
    start_counts = None
    t_start = None
    last_print = -60.0
    while not rospy.is_shutdown() and (t_start is None or
                                       time.time() - t_start < 60.0 * args.minutes):
        time.sleep(5.0)
        now = time.time() - t0
        rss = rss_kb(args.pid)
        if (t_start is None and now >= args.warmup and
                (checkpoint_written(args.checkpoint_dir) or now > 600.0)):
            start_counts, t_start = dict(counts), time.time()
            print("soak: warm-up done after %.0f s (RSS %.1f MiB); %.0f min from here" %
                  (now, rss / 1024.0, args.minutes), flush=True)
        if t_start is not None:
            run.append((time.time() - t_start, rss))
        if now - last_print >= 60.0:
            last_print = now
            print("soak: t=%5.0f s RSS %.1f MiB in %d depth %d windows %d" %
                  (now, rss / 1024.0, counts["in"], counts["depth"], counts["consistency"]),
                  flush=True)
    window = 120.0
    span = time.time() - t_start
    first = [r for t, r in run if t <= window]
    final = [r for t, r in run if t >= span - window]
    start_rss, end_rss = statistics.median(first), statistics.median(final)
    growth = 100.0 * (end_rss - start_rss) / start_rss
    n = {k: counts[k] - start_counts[k] for k in counts}
    print("soak: RSS samples every 5 s: min %.1f MiB, max %.1f MiB over the run" %
          (min(r for _, r in run) / 1024.0, max(r for _, r in run) / 1024.0))
    print("soak: %.1f min after warm-up: RSS start %.1f MiB, end %.1f MiB (medians of the "
          "first and last 2 minutes), growth %+.2f %%" %
          (span / 60.0, start_rss / 1024.0, end_rss / 1024.0, growth))
    print("soak: frames in %d (%.2f Hz), depth out %d (%.2f Hz), consistency windows %d, "
          "fine-tuning updates kept %d, rolled back %d; weights version %d, step %d" %
          (n["in"], n["in"] / span, n["depth"], n["depth"] / span, n["consistency"],
           n["updates"], n["rollbacks"], last["version"], last["step"]))
    print("soak: %d warning/error lines%s" % (len(errors), ":" if errors else ""))
    for e in errors[:20]:
        print("  " + e)
    ok = growth < 2.0 and n["depth"] > 0 and n["consistency"] > 0
    print("soak: %s" % ("PASS" if ok else "FAIL"))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
