#!/usr/bin/env bash
# Trains the two shipped models and exports them (docs/training.md has their cards):
# - models/default_metric.rcvc (config/train_metric.yaml): DFA + VDA, the drives' known
#   poses warp the source frames (metric depth), PoseNet trained beside on the same poses;
#   then PoseNet alone, its rotation weighted 10x (config/train_posenet.yaml): the metric
#   run's PoseNet had learnt no rotation at equal weights;
# - models/default.rcvc (config/train_default.yaml): the paper's setting, PoseNet's poses,
#   DFA + VDA, relative depth, fine-tuned from the PoseNet stage.
# Renders the data first when it is missing (training town seed 1, validation town seed
# 7, a town no model trains on: seed 11). Every stage resumes (rerun after an
# interruption); runs keep a checkpoint every 250 steps, scored on the validation town by
# scripts/val_curve.sh into <run>/val.csv (PoseNet stage: rcvc_eval --poses), and the best
# one is exported.
# Steps: RCVC_METRIC_STEPS (default 2250), RCVC_RELATIVE_STEPS (default 750).
# Threads: RCVC_TRAIN_THREADS (default: all cores). Binaries: a frozen copy in
# build/frozen (a rebuild during training does not change the running recipe).
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$RCVC_ROOT"
threads="${RCVC_TRAIN_THREADS:-0}"
source scripts/train_lib.sh
frozen=build/frozen
freeze_binaries "$frozen"
render_towns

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

# Scores each kept checkpoint of a run once on the validation town with rcvc_eval and appends
# "step,<fields>" to a CSV (resumable: scored steps are skipped).
#   score_steps RUN CSV HEADER FIELDS rcvc_eval-args...   FIELDS: a Python expression of the
#   JSON `d` giving the CSV fields after the step.
score_steps() {
  local run="$1" csv="$2" header="$3" fields="$4" f step
  shift 4
  [ -f "$csv" ] || echo "$header" > "$csv"
  for f in "$run"/steps/step_*.rcvc; do
    step=$((10#$(basename "$f" .rcvc | sed 's/step_//')))
    if cut -d, -f1 "$csv" | grep -qx "$step"; then continue; fi
    "$frozen/rcvc_eval" --model "$f" --data build/data/val --threads 1 "$@" \
      --json "$run/score.json" > /dev/null 2>&1
    /usr/bin/python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2] + ',' + ($fields))" \
      "$run/score.json" "$step" >> "$csv"
  done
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

# PoseNet alone from the best metric checkpoint: 2000 steps, kept every 250, the one with
# the lowest rotation error on the validation town (rcvc_eval --poses) goes on.
posenet=build/train/posenet
"$frozen/rcvc_train" --threads "$threads" --resume --config config/train_posenet.yaml \
  --init "$best_metric" --keep-every 250
pose_csv="$posenet/val_poses.csv"
score_steps "$posenet" "$pose_csv" \
  "step,rotation_error_deg,translation_error_m,photometric_posenet,photometric_true_pose" \
  "'%.4f,%.4f,%.4f,%.4f' % (d['rotation_error_deg'], d['translation_error_m'], d['photometric_posenet'], d['photometric_true_pose'])" \
  --poses
best_posenet=$(awk -F, 'NR > 1 && (best == "" || $2 < best) {best = $2; step = $1}
  END {printf "%s/steps/step_%06d.rcvc\n", run, step}' run="$posenet" "$pose_csv")
echo "train_default: PoseNet from $best_posenet"
export_model "$best_posenet" models/default_metric.rcvc config/train_metric.yaml

# The relative model: PoseNet's poses warp the sources (the paper's setting).
relative=build/train/relative
# (--init is ignored once the run has a checkpoint to resume.)
train "$relative" "${RCVC_RELATIVE_STEPS:-750}" --config config/train_default.yaml --init "$best_posenet"
# The relative model is shipped for scale_mode camera_height: the kept checkpoint whose
# ground fits are accepted on the most validation frames (rcvc_eval --camera-height, the
# nodelet's fit), the lower median-scaled validation abs_rel among equals.
ground_csv="$relative/val_ground.csv"
score_steps "$relative" "$ground_csv" \
  "step,ground_fits_accepted,ground_fits,camera_height_scale,median_ratio,abs_rel_median_scaled" \
  "'%d,%d,%.4f,%.4f,%.4f' % (d['ground_fits_accepted'], d['ground_fits'], d['camera_height_scale'], d['median_ratio'], d['subsets']['all']['abs_rel'])" \
  --median-scaling on --camera-height 1.65
best_relative=$(awk -F, 'NR > 1 && (best == "" || $2 > best || ($2 == best && $6 < rel)) {best = $2; rel = $6; step = $1}
  END {printf "%s/steps/step_%06d.rcvc\n", run, step}' run="$relative" "$ground_csv")
echo "train_default: relative model from $best_relative"
cp "$best_relative" "$relative/best.rcvc"
export_model "$best_relative" models/default.rcvc config/train_default.yaml
