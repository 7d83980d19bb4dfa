#!/usr/bin/env bash
# The ablation of docs/training.md: baseline, +DFA, +VDA, +DFA+VDA and +PC (point-cloud
# alignment in place of VDA), each trained 300 steps (320x96, batch 4, seed 0, the same
# data order) from the same start: the step-600 warm-up checkpoint of
# scripts/train_default.sh (photometric + smoothness for DepthNet/PoseNet, L_RE for
# OffsetNet). The +DFA+VDA row is the default run's own step-900 checkpoint. Each is then
# scored by rcvc_eval on the synthetic test split (all / motion / static), next to a
# constant-depth predictor; the table goes to build/ablation/table.md.
# Resumable: a finished variant is kept, an interrupted one resumes.
# Threads per run: RCVC_TRAIN_THREADS (default 1: it runs beside train_default.sh).
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
cd "$RCVC_ROOT"
threads="${RCVC_TRAIN_THREADS:-1}"
data=build/data/synth
abl=build/ablation
wait_for() {  # a checkpoint folder of the previous recipe (PoseNet from scratch)
  if [ ! -f "$1/checkpoint.rcvc" ]; then
    echo "ablation: $1 is missing: it came from the previous relative recipe" \
      "(config/train_default.yaml to steps 600 and 900, before scripts/train_default.sh" \
      "trained the metric model); the ablation is to be redone on the new runs" >&2
    exit 1
  fi
}
mkdir -p "$abl"
wait_for build/train/warmup
train() {  # name, flags...
  local name="$1" dir="$abl/$1"
  shift
  if [ ! -d "$dir" ]; then
    rm -rf "$dir.tmp" && cp -r build/train/warmup "$dir.tmp" && mv "$dir.tmp" "$dir"
  fi
  "$bin/rcvc_train" --config config/train_default.yaml --out "$dir" --threads "$threads" \
    --resume --max-steps 900 "$@"
}
train baseline --no-dfa --no-vda
train dfa --no-vda
train vda --no-dfa
train pc --no-dfa --no-vda --pc-loss
wait_for build/train/dfa_vda_900
rm -rf "$abl/dfa_vda" && cp -r build/train/dfa_vda_900 "$abl/dfa_vda"
for v in baseline dfa vda dfa_vda pc; do
  "$bin/rcvc_eval" --model "$abl/$v/checkpoint.rcvc" --data "$data" \
    --threads "$threads" --json "$abl/$v.json"
done
"$bin/rcvc_eval" --constant --data "$data" --json "$abl/constant.json"
/usr/bin/python3 scripts/ablation_table.py "$abl" | tee "$abl/table.md"
