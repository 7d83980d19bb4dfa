#!/usr/bin/env bash
# The validation curve of a training run: scores every kept checkpoint
# (<run>/steps/step_NNNNNN.rcvc, rcvc_train --keep-every) with rcvc_eval on a validation
# town, appends "step,hours,abs_rel,a1,abs_rel_median_scaled,a1_median_scaled,floor_share,
# real_abs_rel_median_scaled,real_abs_rel" to <run>/val.csv (hours = the run's training time
# up to that step, from log.csv; real_*: the KITTI frames with LiDAR, RCVC_REAL_EVAL, default
# ../shared/data/real/kitti_object, --crop none, median-scaled and as predicted; -1 where the
# folder is missing), and with --watch keeps going while the run trains. Already scored steps
# are skipped (resumable).
#   scripts/val_curve.sh RUN_DIR VAL_DATA [--watch]
# Binaries: RCVC_BIN (default the workspace's; training uses a frozen copy).
set -euo pipefail
source "$(dirname "$0")/env.sh"
run="$1" val="$2" watch="${3:-}"
bin="${RCVC_BIN:-$RCVC_WS/devel/lib/rcvc_depth}"
csv="$run/val.csv"
real="${RCVC_REAL_EVAL:-$RCVC_ROOT/../shared/data/real/kitti_object}"
[ -f "$csv" ] || echo "step,hours,abs_rel,a1,abs_rel_median_scaled,a1_median_scaled,floor_share,real_abs_rel_median_scaled,real_abs_rel" > "$csv"
json_value() { /usr/bin/python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(eval(sys.argv[2]))" "$@"; }
score_all() {
  for f in "$run"/steps/step_*.rcvc; do
    [ -f "$f" ] || continue
    step=$((10#$(basename "$f" .rcvc | sed 's/step_//')))
    if cut -d, -f1 "$csv" | grep -qx "$step"; then continue; fi
    # log.csv's seconds restart at each resume: add up the segments.
    secs=$(awk -F, -v s="$step" 'NR > 1 {if ($12 + 0 < prev) base += prev; prev = $12 + 0;
      if ($1 == s) t = base + prev} END {print t}' "$run/log.csv")
    hours=$(awk -v t="${secs:-0}" 'BEGIN {printf "%.3f", t / 3600}')
    tmp=$(mktemp -d)
    "$bin/rcvc_eval" --model "$f" --data "$val" --threads 1 --json "$tmp/auto.json" > /dev/null 2>&1
    "$bin/rcvc_eval" --model "$f" --data "$val" --threads 1 --median-scaling on \
      --json "$tmp/ms.json" > /dev/null 2>&1
    line="$step,$hours,$(json_value "$tmp/auto.json" "round(d['subsets']['all']['abs_rel'],4)")"
    line="$line,$(json_value "$tmp/auto.json" "round(d['subsets']['all']['a1'],4)")"
    line="$line,$(json_value "$tmp/ms.json" "round(d['subsets']['all']['abs_rel'],4)")"
    line="$line,$(json_value "$tmp/ms.json" "round(d['subsets']['all']['a1'],4)")"
    line="$line,$(json_value "$tmp/auto.json" "round(d.get('floor_share', -1),5)")"
    if [ -d "$real/velodyne" ]; then
      for ms in on off; do
        "$bin/rcvc_eval" --model "$f" --data "$real" --gt kitti-object --crop none --threads 1 \
          --median-scaling "$ms" --json "$tmp/real.json" > /dev/null 2>&1
        line="$line,$(json_value "$tmp/real.json" "round(d['subsets']['all']['abs_rel'],4)")"
      done
    else
      line="$line,-1,-1"
    fi
    echo "$line" >> "$csv"
    echo "val_curve: $line"
    rm -rf "$tmp"
  done
}
score_all
if [ "$watch" = "--watch" ]; then
  while true; do
    sleep 60
    score_all
  done
fi
