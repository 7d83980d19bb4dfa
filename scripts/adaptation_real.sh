#!/usr/bin/env bash
# Online adaptation on the two real KITTI drives (../shared/data/real/kitti_odometry_clip1,
# clip2; 51 gray frames each, their poses), scored on the three KITTI frames with LiDAR
# (kitti_object: never adapted or trained on). For each clip in turn: rcvc_adapt from the
# shipped metric model with the recipe's flags, the adapted DepthNet exported, rcvc_eval
# --gt kitti-object --crop none median-scaled and in metres. One row per clip on stdout
# and appended to build/adapt_real/results.tsv (name, clip, flags, the two abs_rel, the
# kept / rolled-back updates, seconds). docs/adaptation.md has the tables.
#   bash scripts/adaptation_real.sh NAME [rcvc_adapt flags ...]
#   e.g. bash scripts/adaptation_real.sh gt4 --gt-poses --fine-tune --passes 4
# Threads: RCVC_THREADS (default 2). Clips: RCVC_CLIPS (default "clip1 clip2").
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
name="$1"
shift
threads="${RCVC_THREADS:-2}"
real="$RCVC_ROOT/../shared/data/real"
out="$RCVC_ROOT/build/adapt_real"
mkdir -p "$out"
source "$RCVC_ROOT/scripts/train_lib.sh"
score() { kitti_object_abs_rel "$1" "$2" "$out/score.json"; }  # model, on|off
for clip in ${RCVC_CLIPS:-clip1 clip2}; do
  model="$out/${name}_$clip.rcvc"
  t0=$(date +%s)
  "$bin/rcvc_adapt" --model "$RCVC_ROOT/models/default_metric.rcvc" \
    --drive "$real/kitti_odometry_$clip" --threads "$threads" --export "$model" "$@" \
    > "$out/${name}_$clip.log" 2>&1
  t1=$(date +%s)
  summary=$(grep -E "^rcvc_adapt: [0-9]+ windows" "$out/${name}_$clip.log" | tail -n 1)
  row="$name	$clip	$*	$(score "$model" on)	$(score "$model" off)	$((t1 - t0)) s	$summary"
  echo "$row" | tee -a "$out/results.tsv"
done
