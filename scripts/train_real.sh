#!/usr/bin/env bash
# The real-camera stage (config/train_real.yaml, docs/training.md "Real drives in
# training"): fine-tunes a metric model (RCVC_REAL_INIT, default models/default_metric.rcvc;
# the shipped one came from the synthetic stages' model, docs/training.md) on a varied
# synthetic town (build/data/synth_real, rendered here when missing) and the real KITTI
# odometry clips at once, keeps a checkpoint every
# RCVC_REAL_KEEP steps (default 250) and scores each on the validation town and on the KITTI
# frames with LiDAR (scripts/val_curve.sh: <run>/val.csv). Resumable.
#   scripts/train_real.sh [RUN_DIR [rcvc_train flags...]]
# Steps: RCVC_REAL_STEPS (default 1000). Threads: RCVC_TRAIN_THREADS (default all cores).
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$RCVC_ROOT"
source scripts/train_lib.sh
freeze_binaries build/frozen
render_towns
synth build/data/synth_real --drives 14 --test-drives 2 --frames 200 --seed 1 \
  --vary layout,shadows,texture,sensor,narrow,intrinsics
run="${1:-build/train/real}"
[ $# -gt 0 ] && shift
"$RCVC_BIN/rcvc_train" --config config/train_real.yaml --init "${RCVC_REAL_INIT:-models/default_metric.rcvc}" \
  --threads "${RCVC_TRAIN_THREADS:-0}" --resume --max-steps "${RCVC_REAL_STEPS:-1000}" \
  --keep-every "${RCVC_REAL_KEEP:-250}" --out "$run" "$@"
scripts/val_curve.sh "$run" build/data/val
