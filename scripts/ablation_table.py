#!/usr/bin/env python3
"""The ablation's tables (Markdown) from the runs of scripts/ablation.sh.

    scripts/ablation_table.py [ABLATION_DIR | PIECES_DIR] [--stage N] [--warmup N]
    scripts/ablation_table.py ABLATION_DIR --seed N --write-piece OUT.json [--config F]
        [--poses dataset|posenet]

Reads <dir>/s<seed>/<arm>/eval/<stage>_<town>_<metres|median>.json (rcvc_eval) and each
run's log.csv, or, where the folder holds seed<N>.json files, the committed pieces that
scripts/ablation.sh --seed N wrote (docs/ablation: one seed's scores and step times each;
--write-piece writes one from a run folder). The stage is the last one every run of every
arm was scored at (or --stage).
Prints, per arm, mean +- standard deviation over the seeds of every metric (synthetic test
split all / motion / static, the unseen town, in metres and median-scaled), each arm's
difference to the baseline paired by seed (a seed's arms share its warm-up) with its
standard error and whether it exceeds two of them, the curve of abs_rel over the stages,
the step time of each arm and the paper's table beside it.
"""
import glob
import json
import math
import os
import re
import statistics
import sys

ARMS = [("baseline", "baseline (L_ph + L_sm)"), ("dfa", "+ DFA"), ("vda", "+ VDA"),
        ("dfa_vda", "+ DFA + VDA"), ("pc", "+ PC (L_pc in place of VDA)")]
METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
# Student's t, two-sided 95 %, by degrees of freedom (with 3 seeds 2 SE is not a 95 % test).
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}
# The paper's Table (ablation, KITTI Eigen split, ResNet-18 640x192, 20 epochs, median-scaled).
PAPER = {"baseline": (0.124, 0.855), "dfa": (0.114, 0.877), "vda": (0.110, 0.885),
         "dfa_vda": (0.106, 0.881)}


def fmt(m, v):
    return ("%.4f" if m in ("abs_rel", "sq_rel", "rmse_log") else "%.3f") % v


def mean_std(values):
    if not values:
        return float("nan"), float("nan")
    return statistics.mean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def cell(m, values):
    mu, sd = mean_std(values)
    if len(values) == 1:  # one seed: no spread to show
        return fmt(m, mu)
    return "%s ± %s" % (fmt(m, mu), fmt(m, sd)) if values else "-"


def load(path):
    with open(path) as f:
        return json.load(f)


def step_seconds(log_csv, after):
    """Median seconds per step of the rows past `after` (log.csv's clock restarts on resume)."""
    rows = []
    with open(log_csv) as f:
        header = f.readline().strip().split(",")
        i_step, i_sec = header.index("step"), header.index("seconds")
        for line in f:
            p = line.strip().split(",")
            if len(p) > i_sec:
                rows.append((int(p[i_step]), float(p[i_sec])))
    d = [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in zip(rows, rows[1:])
         if s1 > s0 and t1 > t0 and s0 >= after]
    return statistics.median(d) if d else float("nan")


class Ablation:
    def __init__(self, folder, prefix=""):
        self.folder = folder
        self.prefix = prefix  # "" (known poses) or "posenet_"
        seeds = sorted(int(m.group(1)) for m in
                       (re.match(r"s(\d+)$", os.path.basename(p))
                        for p in glob.glob(os.path.join(folder, "s*"))) if m)
        # The seeds that have runs of this pose source.
        self.seeds = [s for s in seeds if any(os.path.isdir(self.run(s, a)) for a, _ in ARMS)]

    def run(self, seed, arm):
        return os.path.join(self.folder, "s%d" % seed, self.prefix + arm)

    def stages_of(self, seed, arm):
        names = glob.glob(os.path.join(self.run(seed, arm), "eval", "*_unseen_metres.json"))
        return {int(os.path.basename(n).split("_")[0]) for n in names}

    def complete_stages(self):
        """The stages at which every arm of every seed has its scores."""
        sets = [self.stages_of(s, a) for s in self.seeds for a, _ in ARMS]
        return sorted(set.intersection(*sets)) if sets and all(sets) else []

    def score(self, seed, arm, stage, town, scaling):
        p = os.path.join(self.run(seed, arm), "eval", "%d_%s_%s.json" % (stage, town, scaling))
        return load(p) if os.path.exists(p) else None

    def scores(self, arm, stage, town, scaling):
        """One rcvc_eval JSON per seed (seeds missing it are left out)."""
        out = {s: self.score(s, arm, stage, town, scaling) for s in self.seeds}
        return {s: v for s, v in out.items() if v is not None}

    def step_seconds(self, seed, arm, warmup):
        p = os.path.join(self.run(seed, arm), "log.csv")
        return step_seconds(p, warmup) if os.path.exists(p) else float("nan")

    def constant(self, town):
        p = os.path.join(self.folder, "constant", "%s_median.json" % town)
        return load(p) if os.path.exists(p) else None

    def inference(self):
        p = os.path.join(self.folder, "inference.txt")
        if not os.path.exists(p):
            return None
        with open(p) as f:
            return f.read().strip()


class Pieces(Ablation):
    """The committed pieces (docs/ablation/seed<N>.json), one seed each, known poses."""

    def __init__(self, folder, prefix=""):
        self.folder = folder
        self.prefix = prefix
        self.pieces = {}
        for p in sorted(glob.glob(os.path.join(folder, "seed*.json"))):
            d = load(p)
            if d.get("poses", "dataset") == ("dataset" if prefix == "" else prefix.rstrip("_")):
                self.pieces[int(d["seed"])] = d
        self.seeds = sorted(self.pieces)

    def stages_of(self, seed, arm):
        arms = self.pieces[seed]["arms"]
        return {int(k) for k in arms[arm]["scores"]} if arm in arms else set()

    def score(self, seed, arm, stage, town, scaling):
        try:
            return self.pieces[seed]["arms"][arm]["scores"][str(stage)][town][scaling]
        except KeyError:
            return None

    def step_seconds(self, seed, arm, warmup):
        return float(self.pieces[seed]["arms"].get(arm, {}).get("step_seconds", float("nan")))

    def constant(self, town):
        for d in self.pieces.values():
            if town in d.get("constant", {}):
                return d["constant"][town]
        return None

    def inference(self):
        return None


def open_ablation(folder, prefix):
    if glob.glob(os.path.join(folder, "seed*.json")):
        return Pieces(folder, prefix)
    return Ablation(folder, prefix)


TOWNS = ["synth", "unseen", "val"]
SCALINGS = ["metres", "median"]


def run_output(cmd):
    import subprocess
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def write_piece(folder, seed, out, config, warmup, df_switch, threads, commit, poses="dataset"):
    """One seed's scores, step times and what produced them, as a small JSON file; poses
    "dataset" (the runs s<seed>/<arm>) or "posenet" (s<seed>/posenet_<arm>)."""
    ab = Ablation(folder, "" if poses == "dataset" else poses + "_")
    if seed not in ab.seeds:
        raise SystemExit("ablation_table: %s has no runs of seed %d" % (folder, seed))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    towns = {}
    with open(os.path.join(root, "scripts", "train_lib.sh")) as f:
        for line in f:
            m = re.match(r"\s*synth build/data/(\w+) (.*)$", line)
            if m:
                towns[m.group(1)] = m.group(2).strip()
    cpu = [l.split(":", 1)[1].strip() for l in run_output(["lscpu"]).splitlines()
           if l.startswith("Model name")]
    with open(config) as f:
        config_text = f.read()
    piece = {
        "format": "rcvc_ablation_piece 1", "seed": seed, "poses": poses,
        "commit": commit or run_output(["git", "-C", root, "rev-parse", "HEAD"]),
        "written": run_output(["date", "-u", "+%FT%TZ"]),
        "cpu": cpu[0] if cpu else "", "threads": threads,
        "config": os.path.relpath(config, root) if os.path.isabs(config) else config,
        "config_text": config_text, "warmup": warmup, "df_switch": df_switch,
        "data_seeds": towns, "arms": {}, "constant": {},
    }
    for town in TOWNS:
        c = ab.constant(town)
        if c is not None:
            piece["constant"][town] = c
    for arm, _ in ARMS:
        if not os.path.isdir(ab.run(seed, arm)):
            continue
        scores = {}
        for stage in sorted(ab.stages_of(seed, arm)):
            scores[str(stage)] = {}
            for t in TOWNS:
                for sc in SCALINGS:
                    e = ab.score(seed, arm, stage, t, sc)
                    if e is not None:  # the scores; the run's paths say nothing here
                        e = {k: v for k, v in e.items() if k not in ("model", "split")}
                        scores[str(stage)].setdefault(t, {})[sc] = e
        piece["arms"][arm] = {"step_seconds": ab.step_seconds(seed, arm, warmup), "scores": scores}
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(piece, f, indent=1, sort_keys=True)
        f.write("\n")
    os.replace(tmp, out)
    return 0


def values(scores, subset, metric):
    return [d["subsets"][subset][metric] for d in scores.values() if subset in d["subsets"]]


def paired(ab, arm, stage, town, scaling, subset, metric):
    """The arm minus the baseline, seed by seed: mean, standard error, n."""
    a = ab.scores(arm, stage, town, scaling)
    b = ab.scores("baseline", stage, town, scaling)
    d = [a[s]["subsets"][subset][metric] - b[s]["subsets"][subset][metric]
         for s in sorted(set(a) & set(b)) if subset in a[s]["subsets"]]
    if len(d) < 2:
        return float("nan"), float("nan"), len(d)
    return statistics.mean(d), statistics.stdev(d) / math.sqrt(len(d)), len(d)


GROUPS = [("", "Known poses (the drives' poses.txt warp the sources: metric depth)", True),
          ("posenet_", "PoseNet's poses (the paper's setting: relative depth, Adam 2e-5)", False)]


def main(argv):
    folder = "build/ablation"
    stage = seed = piece = commit = None
    warmup, df_switch, threads = 600, 836, 0
    config = "config/train_metric.yaml"
    poses = "dataset"
    args = list(argv)
    while args:
        a = args.pop(0)
        if a == "--stage":
            stage = int(args.pop(0))
        elif a == "--warmup":
            warmup = int(args.pop(0))
        elif a == "--seed":
            seed = int(args.pop(0))
        elif a == "--write-piece":
            piece = args.pop(0)
        elif a == "--config":
            config = args.pop(0)
        elif a == "--df-switch":
            df_switch = int(args.pop(0))
        elif a == "--threads":
            threads = int(args.pop(0))
        elif a == "--commit":  # what the piece ran (ablation.sh: HEAD when it started)
            commit = args.pop(0)
        elif a == "--poses":  # of --write-piece: dataset (default) or posenet
            poses = args.pop(0)
            if poses not in ("dataset", "posenet"):
                raise SystemExit("ablation_table: --poses is dataset or posenet, not " + poses)
        else:
            folder = a
    if piece is not None:
        if seed is None:
            raise SystemExit("ablation_table: --write-piece needs --seed N")
        return write_piece(folder, seed, piece, config, warmup, df_switch, threads, commit, poses)
    printed = 0
    for prefix, label, metric in GROUPS:
        ab = open_ablation(folder, prefix)
        done = ab.complete_stages()
        if not ab.seeds or not done:
            print("# %s\n\nablation_table: no stage at which every arm of every seed (%s) is "
                  "scored yet\n" % (label, ab.seeds or "none"))
            continue
        at = done[-1] if stage is None else stage
        if at not in done:
            print("# %s\n\nablation_table: stage %d is not complete (complete: %s)\n"
                  % (label, at, done))
            continue
        print("# %s\n" % label)
        report(ab, at, done, warmup, metric)
        print()
        printed += 1
    return 0 if printed else 1


def report(ab, stage, done, warmup, metric):
    n = len(ab.seeds)
    print("## Ablation at step %d (%d cross-view steps after the %d-step warm-up), %d seeds (%s)\n"
          % (stage, stage - warmup, warmup, n, ", ".join(map(str, ab.seeds))))
    print("Mean ± standard deviation over the seeds. Synthetic test split (198 frames), "
          "median-scaled as in the paper:\n")
    print("| arm | " + " | ".join(METRICS) + " |")
    print("|---" * (len(METRICS) + 1) + "|")
    for arm, label in ARMS:
        sc = ab.scores(arm, stage, "synth", "median")
        print("| %s | %s |" % (label, " | ".join(cell(m, values(sc, "all", m)) for m in METRICS)))
    const = ab.constant("synth")
    if const is not None:
        c = const["subsets"]["all"]
        print("| constant depth | %s |" % " | ".join(fmt(m, c[m]) for m in METRICS))

    print("\nabs_rel by subset and town (mean ± std%s):\n"
          % ("; metres: no scaling, the model is metric" if metric else ", median-scaled"))
    cols = [("synth", "median", "motion", "test motion"), ("synth", "median", "static", "test static"),
            ("unseen", "median", "all", "unseen town"), ("val", "median", "all", "validation town")]
    if metric:
        cols += [("synth", "metres", "all", "test, metres"), ("unseen", "metres", "all", "unseen, metres")]
    print("| arm | " + " | ".join(c[3] for c in cols) + " | unseen a1 |")
    print("|---" * (len(cols) + 2) + "|")
    for arm, label in ARMS:
        cells = [cell("abs_rel", values(ab.scores(arm, stage, t, s), sub, "abs_rel"))
                 for t, s, sub, _ in cols]
        cells.append(cell("a1", values(ab.scores(arm, stage, "unseen", "median"), "all", "a1")))
        print("| %s | %s |" % (label, " | ".join(cells)))

    if n < 2:
        print("\nEach arm minus the baseline, paired by seed: needs two seeds or more (one so far).")
    else:
        paired_table(ab, stage, n, metric)
    curve(ab, done)
    step_times(ab, warmup, metric)
    paper(ab, stage)


def paired_table(ab, stage, n, metric):
    print("\nEach arm minus the baseline, paired by seed: mean difference (standard error); "
          "**bold** where |difference| > 2 standard errors, † where it also exceeds Student's "
          "t (two-sided 95 %%, n - 1 = %d degrees of freedom: %.2f standard errors) (n = %d seeds):\n"
          % (n - 1, T975.get(n - 1, 2.0), n))
    diffs = [("synth", "median", "all", "test abs_rel"),
             ("synth", "median", "motion", "motion"), ("synth", "median", "static", "static"),
             ("unseen", "median", "all", "unseen town")]
    if metric:
        diffs.append(("synth", "metres", "all", "test, metres"))
    print("| arm | " + " | ".join(c[3] for c in diffs) + " | test a1 |")
    print("|---" * (len(diffs) + 2) + "|")
    for arm, label in ARMS[1:]:
        cells = []
        for t, s, sub, _ in diffs + [("synth", "median", "all", "a1")]:
            metric = "a1" if _ == "a1" else "abs_rel"
            mu, se, k = paired(ab, arm, stage, t, s, sub, metric)
            txt = "%+.4g (%.2g)" % (mu, se)
            if k >= 2 and abs(mu) > T975.get(k - 1, 2.0) * se:
                txt += " †"
            cells.append("**%s**" % txt if k >= 2 and abs(mu) > 2 * se else txt)
        print("| %s | %s |" % (label, " | ".join(cells)))


def curve(ab, done):
    print("\nThe curve: test abs_rel (median-scaled), mean ± std over the seeds, at each stage:\n")
    print("| arm | " + " | ".join("step %d" % s for s in done) + " |")
    print("|---" * (len(done) + 1) + "|")
    for arm, label in ARMS:
        print("| %s | %s |" % (label, " | ".join(
            cell("abs_rel", values(ab.scores(arm, s, "synth", "median"), "all", "abs_rel"))
            for s in done)))


def step_times(ab, warmup, metric):
    print("\nTraining step time (median seconds per step after the warm-up, batch 4, 320x96, "
          "from log.csv; the machine was shared with other work) and inference:\n")
    print("| arm | s / step (mean over seeds) | x baseline |")
    print("|---|---|---|")
    base = None
    for arm, label in ARMS:
        t = [ab.step_seconds(s, arm, warmup) for s in ab.seeds]
        t = [x for x in t if not math.isnan(x)]
        mu = statistics.mean(t) if t else float("nan")
        base = mu if arm == "baseline" else base
        print("| %s | %.2f | %.2f |" % (label, mu, mu / base if base else float("nan")))
    timing = ab.inference()
    if metric and timing:
        print("\n" + timing)


def paper(ab, stage):
    print("\nThe paper's ablation (KITTI Eigen split, ResNet-18 640x192, ImageNet-initialised, "
          "20 epochs; median-scaled):\n")
    print("| arm | paper abs_rel | paper a1 | here abs_rel (mean) | here a1 (mean) |")
    print("|---|---|---|---|---|")
    for arm, label in ARMS:
        sc = ab.scores(arm, stage, "synth", "median")
        p = PAPER.get(arm)
        print("| %s | %s | %s | %.4f | %.3f |" % (
            label, "%.3f" % p[0] if p else "-", "%.3f" % p[1] if p else "-",
            mean_std(values(sc, "all", "abs_rel"))[0], mean_std(values(sc, "all", "a1"))[0]))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
