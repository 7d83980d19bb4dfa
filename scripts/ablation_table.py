#!/usr/bin/env python3
"""Prints the ablation table (Markdown) from the rcvc_eval JSON files of scripts/ablation.sh."""
import json
import os
import sys

ROWS = [("baseline", "baseline (L_ph + L_sm)"), ("dfa", "+ DFA"), ("vda", "+ VDA"),
        ("dfa_vda", "+ DFA + VDA"), ("pc", "+ PC (L_pc instead of VDA)"),
        ("constant", "constant depth")]
METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]


def main(folder):
    runs = {}
    for key, _ in ROWS:
        path = os.path.join(folder, key + ".json")
        if os.path.exists(path):
            with open(path) as f:
                runs[key] = json.load(f)["subsets"]
    print("| run | " + " | ".join(METRICS) + " | abs_rel motion | abs_rel static |")
    print("|---" * (len(METRICS) + 3) + "|")
    for key, label in ROWS:
        if key not in runs:
            continue
        s = runs[key]
        cells = ["%.4f" % s["all"][m] if m in ("abs_rel", "sq_rel", "rmse_log")
                 else "%.3f" % s["all"][m] for m in METRICS]
        sub = ["%.4f" % s[k]["abs_rel"] if k in s else "-" for k in ("motion", "static")]
        print("| %s | %s | %s |" % (label, " | ".join(cells), " | ".join(sub)))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "build/ablation")
