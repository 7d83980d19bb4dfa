#!/usr/bin/env bash
# The shipped models' figures (docs/training.md, README): rcvc_eval of
# models/default_metric.rcvc (metric: no scaling, and median-scaled) and models/default.rcvc
# (median-scaled) on the synthetic test split, the unseen town (rcvc_synth seed 11) and the
# three real KITTI object frames (Velodyne ground truth, per frame), beside constant depth;
# both PoseNets against the drives' poses (rcvc_eval --poses); then each run's validation
# curve (build/train/*/val.csv, the PoseNet stage's val_poses.csv). Renders the data when missing
# (the seeds of scripts/train_default.sh). Threads: RCVC_EVAL_THREADS (default all cores).
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$RCVC_ROOT"
bin="${RCVC_BIN:-$RCVC_WS/devel/lib/rcvc_depth}"
threads="${RCVC_EVAL_THREADS:-0}"
[ -f build/data/synth/splits/synthetic/test_files.txt ] ||
  "$bin/rcvc_synth" --out build/data/synth --drives 14 --test-drives 2 --frames 200 --seed 1
[ -f build/data/unseen/splits/synthetic/test_files.txt ] ||
  "$bin/rcvc_synth" --out build/data/unseen --drives 2 --test-drives 2 --frames 100 --seed 11
kitti=../shared/data/real/kitti_object
evaluate() {  # title, rcvc_eval arguments...
  echo "### $1"
  shift
  "$bin/rcvc_eval" --threads "$threads" "$@" 2>/dev/null |
    grep -E "^\| |^depth |^median scaling|^camera_height|^rcvc_eval:" || true
  echo
}
for data in build/data/synth build/data/unseen; do
  evaluate "metric model, $data, no scaling" --model models/default_metric.rcvc --data "$data"
  evaluate "metric model, $data, median-scaled" --model models/default_metric.rcvc --data "$data" \
    --median-scaling on
  evaluate "relative model, $data, median-scaled (+ scale_mode camera_height's fit)" \
    --model models/default.rcvc --data "$data" --camera-height 1.65
  evaluate "constant depth, $data" --constant --data "$data"
done
evaluate "metric model, KITTI object frames, no scaling" --model models/default_metric.rcvc \
  --data "$kitti" --gt kitti-object --per-frame
evaluate "metric model, KITTI object frames, median-scaled" --model models/default_metric.rcvc \
  --data "$kitti" --gt kitti-object --per-frame --median-scaling on
evaluate "relative model, KITTI object frames, median-scaled" --model models/default.rcvc \
  --data "$kitti" --gt kitti-object --per-frame
evaluate "constant depth, KITTI object frames" --constant --data "$kitti" --gt kitti-object \
  --per-frame
[ -f build/data/val/splits/synthetic/test_files.txt ] ||
  "$bin/rcvc_synth" --out build/data/val --drives 1 --test-drives 1 --frames 60 --seed 7
for data in build/data/val build/data/unseen; do  # the PoseNets against poses.txt
  for model in models/default_metric.rcvc models/default.rcvc; do
    echo "### PoseNet of $model, $data"
    "$bin/rcvc_eval" --threads "$threads" --poses --model "$model" --data "$data" 2>/dev/null |
      grep -E "^\| |^\|t_|^photometric" || true
    echo
  done
done
if [ -f build/train/posenet/val_poses.csv ]; then
  echo "### PoseNet stage (build/train/posenet), rotation error on the validation town"
  cat build/train/posenet/val_poses.csv
  echo
fi
for run in build/train/metric build/train/relative; do
  if [ -f "$run/val.csv" ]; then
    echo "### validation curve of $run (validation town, rcvc_synth seed 7)"
    cat "$run/val.csv"
    echo
  fi
done
