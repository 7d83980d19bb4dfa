#!/usr/bin/env bash
# Does online adaptation help on footage that looks different? Renders two dusk drives
# (rcvc_synth --style dusk: low warm sun, other walls; new seed), adapts the shipped model
# online on drive 1 (rcvc_adapt: the adaptation nodelet's OnlineAdapter, windows in frame
# order, guarded fine-tuning, PoseNet poses), and scores the model before and after with
# rcvc_eval on drive 2's frames (never seen while adapting). docs/adaptation.md has the
# figures. Usage: bash scripts/adaptation_eval.sh [PASSES] [LR]   (defaults 2, 2e-5)
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
passes="${1:-2}"
lr="${2:-2e-5}"
data="$RCVC_ROOT/build/data/dusk"
out="$RCVC_ROOT/build/adapt"
mkdir -p "$out"
[ -d "$data/splits" ] || "$bin/rcvc_synth" --out "$data" --drives 2 --test-drives 1 --frames 160 \
  --seed 21 --style dusk
echo "== before: models/default.rcvc on the dusk test drive"
"$bin/rcvc_eval" --model "$RCVC_ROOT/models/default.rcvc" --data "$data" --threads 2 | grep -E "^\| (subset|all)"
echo "== constant depth"
"$bin/rcvc_eval" --constant --data "$data" --threads 2 | grep -E "^\| all"
echo "== online adaptation on drive 1 ($passes passes, lr $lr)"
"$bin/rcvc_adapt" --model "$RCVC_ROOT/models/default.rcvc" \
  --drive "$data/2026_01_01/2026_01_01_drive_0001_sync" --fine-tune --lr "$lr" --passes "$passes" \
  --threads 2 --export "$out/dusk_adapted.rcvc" | grep -E "^rcvc_adapt"
echo "== after: the adapted model on the dusk test drive"
"$bin/rcvc_eval" --model "$out/dusk_adapted.rcvc" --data "$data" --threads 2 | grep -E "^\| (subset|all)"
