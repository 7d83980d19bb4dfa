#!/usr/bin/env bash
# Trains the shipped metric model and exports it (docs/training.md has its card):
# models/default_metric.rcvc, config/train_metric.yaml, DFA + VDA, the drives' known poses
# warp the source frames (metric depth), PoseNet trained beside on the same poses.
# (models/default.rcvc, the relative PoseNet-trained model, is still the previous
# session's, from config/train_default.yaml; this session's attempts to fine-tune it from
# the metric model collapsed: docs/training.md.) Renders the data first when it is missing (training town seed 1,
# validation town seed 7, a town no model trains on: seed 11). Every stage resumes
# (rerun after an interruption); the run keeps a checkpoint every 250 steps, scored on
# the validation town by scripts/val_curve.sh into <run>/val.csv, and the best one
# (lowest validation abs_rel without scaling) is exported.
# Steps: RCVC_METRIC_STEPS (default 2250).
# Threads: RCVC_TRAIN_THREADS (default: all cores). Binaries: a frozen copy in
# build/frozen (a rebuild during training does not change the running recipe).
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$RCVC_ROOT"
threads="${RCVC_TRAIN_THREADS:-0}"
frozen=build/frozen
if [ ! -x "$frozen/rcvc_train" ]; then
  mkdir -p "$frozen.tmp"
  cp "$RCVC_WS/devel/lib/rcvc_depth/"{rcvc_train,rcvc_eval,rcvc_synth} "$frozen.tmp/"
  rm -rf "$frozen" && mv "$frozen.tmp" "$frozen"
fi
export RCVC_BIN="$RCVC_ROOT/$frozen"
synth() {  # out, flags...
  local out="$1"
  shift
  [ -f "$out/splits/synthetic/test_files.txt" ] || "$frozen/rcvc_synth" --out "$out" "$@"
}
synth build/data/synth --drives 14 --test-drives 2 --frames 200 --seed 1
synth build/data/val --drives 1 --test-drives 1 --frames 60 --seed 7
synth build/data/unseen --drives 2 --test-drives 2 --frames 100 --seed 11

best_of() {  # run dir, val.csv column: the kept checkpoint with the lowest value
  awk -F, -v c="$2" 'NR > 1 && (best == "" || $c < best) {best = $c; step = $1}
    END {printf "%s/steps/step_%06d.rcvc\n", run, step}' run="$1" "$1/val.csv"
}
train() {  # run dir, steps, rcvc_train flags... (a later --keep-every wins)
  local run="$1" steps="$2"
  shift 2
  "$frozen/rcvc_train" --threads "$threads" --resume --max-steps "$steps" --keep-every 250 \
    --out "$run" "$@"
  scripts/val_curve.sh "$run" build/data/val
}

metric=build/train/metric
# Steps 1-836 with w_df = 0.005; from 837 L_DF at the paper's beta (--df-weight -1), which
# branches from steps 650 and 750 showed stable once the depth was trained, while gamma
# stayed 0.005: at 0.05 the same branches collapsed within 15 steps (docs/training.md).
# Steps 2002-2250 at a tenth of the learning rate (the run was interrupted at 2001).
train "$metric" 836 --config config/train_metric.yaml --checkpoint-every 50
train "$metric" 2001 --config config/train_metric.yaml --checkpoint-every 50 --df-weight -1
train "$metric" "${RCVC_METRIC_STEPS:-2250}" --config config/train_metric.yaml --checkpoint-every 50 \
  --df-weight -1 --learning-rate 1e-5
best_metric=$(best_of "$metric" 3)
echo "train_default: metric model from $best_metric"
cp "$best_metric" "$metric/best.rcvc"

export_model() {  # kept checkpoint, destination, config: every network, fp16
  "$frozen/rcvc_train" --config "$3" --init "$1" --export "$2" --export-all --export-only
}
export_model "$best_metric" models/default_metric.rcvc config/train_metric.yaml
