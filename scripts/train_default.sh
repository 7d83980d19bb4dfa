#!/usr/bin/env bash
# Trains the shipped default model (config/train_default.yaml) and exports it to
# models/default.rcvc. Renders the synthetic data first when it is missing. Resumable:
# every stage resumes from build/train/default/checkpoint.rcvc, so rerunning continues.
# Keeps build/train/warmup (the step-600 checkpoint, start of scripts/ablation.sh) and
# build/train/dfa_vda_900 (the +DFA+VDA row of the ablation, 300 steps after warm-up).
# Threads: RCVC_TRAIN_THREADS (default: all cores).
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
data="$RCVC_ROOT/build/data/synth"
out="$RCVC_ROOT/build/train/default"
threads="${RCVC_TRAIN_THREADS:-0}"
cd "$RCVC_ROOT"
if [ ! -f "$data/splits/synthetic/train_files.txt" ]; then
  "$bin/rcvc_synth" --out "$data" --drives 14 --test-drives 2 --frames 200 --seed 1
fi
step_of() {  # the last step logged by the run in $1 (each stage ends on a checkpoint)
  if [ -f "$1/log.csv" ]; then tail -1 "$1/log.csv" | cut -d, -f1; else echo 0; fi
}
train_to() {  # train (resuming) until step $1
  "$bin/rcvc_train" --config config/train_default.yaml --threads "$threads" --resume \
    --max-steps "$1"
}
keep_at() {  # copy the run folder to $2 once it is at step $1
  if [ ! -d "$2" ] && [ "$(step_of "$out")" = "$1" ]; then
    rm -rf "$2.tmp" && cp -r "$out" "$2.tmp" && mv "$2.tmp" "$2"
  fi
}
train_to 600
keep_at 600 build/train/warmup
train_to 900
keep_at 900 build/train/dfa_vda_900
train_to 1600
"$bin/rcvc_train" --config config/train_default.yaml --threads "$threads" --resume \
  --max-steps 1600 --export models/default.rcvc --export-all
