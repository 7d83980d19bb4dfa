#!/usr/bin/env bash
# The paper's ablation on the shipped metric recipe (docs/training.md "The ablation"):
# arms baseline (L_ph + L_sm), + DFA, + VDA, + DFA + VDA and + PC (L_pc in place of VDA),
# each with 3 seeds (weights, data order and augmentation: rcvc_train --seed), the same
# budget for every arm.
#
# Per seed one warm-up run of config/train_metric.yaml to step 600 (L_ph + L_sm for
# DepthNet and PoseNet, known poses; OffsetNet learns L_RE, which does not reach DepthNet):
# the steps every arm of that seed shares, as the shipped recipe does. Each arm then goes on
# from it with its own terms, at the recipe's weights (beta = 0.05 on L_RE, w_df 0.005 to
# step 836 and beta from 837, gamma = w_pc = 0.005: the paper's gamma = 0.05 collapses the
# depth within 15 steps, docs/training.md).
#
# Two pose sources (RCVC_ABLATION_POSES, default "dataset posenet"): the arms above with the
# drives' known poses warping the sources (the metric recipe), and the same arms from the same
# warm-ups with PoseNet's poses (the paper's setting; relative depth; Adam 2e-5 as the
# shipped relative model, at which its fine-tune did not collapse: docs/training.md). Runs:
# <folder>/s<seed>/<arm> and <folder>/s<seed>/posenet_<arm>.
#
# The arms advance together, stage by stage (RCVC_ABLATION_STAGES): every arm and seed
# reaches a stage before any goes on to the next, so whenever the script stops there is a
# complete table at the last stage every run reached. After each stage every run is scored
# by rcvc_eval on the synthetic test split (all / motion / static), on a town no run trains
# on and on the validation town, in metres and median-scaled; the JSON files go to
# <run>/eval/. scripts/ablation_table.py then writes build/ablation/table.md (mean +- std
# over the seeds, the paired difference to the baseline and its standard error, the step
# time of each arm).
#
# Resumable: rerun after an interruption; finished stages are kept and an interrupted run
# resumes from its last checkpoint (every 50 steps). Runs in the background:
#   nohup scripts/ablation.sh > build/ablation/ablation.out 2>&1 &
#   tail build/ablation/progress.log
# Threads: RCVC_TRAIN_THREADS (default: all cores). Seeds: RCVC_ABLATION_SEEDS (default
# "0 1 2"). Folder: RCVC_ABLATION_DIR (default build/ablation). Binaries: a frozen copy in
# <folder>/bin.
#
# One piece (issue: the ablation in pieces that each fit a working day):
#   nohup nice -n 10 scripts/ablation.sh --seed N [--minutes M] [--poses posenet] > build/ablation/seedN.out 2>&1 &
# runs one seed with known poses (--poses posenet: with PoseNet's poses, the paper's setting,
# from the same warm-up; docs/ablation/seedN_posenet.json): its 600-step warm-up and the five arms to step 1000, scored
# at steps 650, 800 and 1000, and writes the piece's scores (not its checkpoints) to
# docs/ablation/seedN.json (scripts/ablation_table.py --write-piece). Before it trains it
# times a few steps of the baseline and of + DFA + VDA and one scoring on this machine, and
# stops, saying so, when the rest of the piece would not end within M minutes (default 170:
# a working day less what the build takes). RCVC_ABLATION_FORCE=1 runs it anyway.
set -euo pipefail
{  # read whole before it runs: editing this file does not change a running ablation
source "$(dirname "$0")/env.sh"
cd "$RCVC_ROOT"
piece="" minutes=170 piece_poses=dataset
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) piece="$2"; shift 2 ;;
    --minutes) minutes="$2"; shift 2 ;;
    --poses) piece_poses="$2"; shift 2 ;;
    *) echo "ablation.sh: unknown argument $1 (--seed N [--minutes M] [--poses dataset|posenet])" >&2; exit 2 ;;
  esac
done
case "$piece_poses" in
  dataset) piece_prefix="" piece_file="" ;;
  posenet) piece_prefix="posenet_" piece_file="_posenet" ;;
  *) echo "ablation.sh: --poses is dataset or posenet, not $piece_poses" >&2; exit 2 ;;
esac
threads="${RCVC_TRAIN_THREADS:-0}"
seeds="${RCVC_ABLATION_SEEDS:-0 1 2}"
poses="${RCVC_ABLATION_POSES:-dataset posenet}"
stages="${RCVC_ABLATION_STAGES:-650 700 800 900 1000 1250 1500}"
if [ -n "$piece" ]; then  # one seed, one pose source, to step 1000
  seeds="$piece" poses="$piece_poses" stages="${RCVC_ABLATION_STAGES:-650 800 1000}"
fi
abl="${RCVC_ABLATION_DIR:-build/ablation}"
arms="baseline dfa vda dfa_vda pc"
# The recipe's cross-view warm-up and its last step with w_df = 0.005 (other values: for a
# quick check of this script only).
warmup="${RCVC_ABLATION_WARMUP:-600}"
df_switch="${RCVC_ABLATION_DF_SWITCH:-836}"
mkdir -p "$abl"

source scripts/train_lib.sh
frozen="$abl/bin"
freeze_binaries "$frozen"

render_towns

progress() { echo "$(date -u +%FT%TZ) $*" | tee -a "$abl/progress.log"; }

arm_flags() {  # the terms of an arm
  case "$1" in
    baseline) echo "--no-dfa --no-vda" ;;
    dfa) echo "--no-vda" ;;
    vda) echo "--no-dfa" ;;
    dfa_vda) echo "" ;;
    pc) echo "--no-dfa --no-vda --pc-loss" ;;
  esac
}

pose_flags() {  # the pose source of a group of arms
  case "$1" in
    dataset) echo "" ;;
    posenet) echo "--pose-source posenet --learning-rate 2e-5" \
      "--trained-on rcvc_synth_seed_1,12_drives,320x96,PoseNet_poses(relative),ablation" ;;
  esac
}

step_of() {  # the step of a run's checkpoint, from its card (0: none)
  local s=""
  [ -f "$1/checkpoint.rcvc" ] &&
    s=$(head -c 4096 "$1/checkpoint.rcvc" | tr -c '[:print:]\n' '\n' | sed -n 's/^step: \([0-9]*\)$/\1/p' | head -n 1)
  echo "${s:-0}"
}

train() {  # run dir, seed, target step, flags...
  local run="$1" seed="$2" target="$3"
  shift 3
  "$frozen/rcvc_train" --config config/train_metric.yaml --seed "$seed" --out "$run" \
    --threads "$threads" --resume --max-steps "$target" --checkpoint-every 50 --keep-every 0 \
    --cross-view-warmup "$warmup" "$@" >> "$run.out" 2>&1
}

evaluate() {  # run dir, stage: rcvc_eval JSON files in <run>/eval/<stage>_<data>_<scaling>.json
  local run="$1" stage="$2" data name scaling
  mkdir -p "$run/eval"
  for data in synth unseen val; do
    for scaling in off on; do
      name="$run/eval/${stage}_${data}_$([ $scaling = on ] && echo median || echo metres).json"
      [ -f "$name" ] && continue
      "$frozen/rcvc_eval" --model "$run/checkpoint.rcvc" --data "build/data/$data" \
        --threads "$threads" --median-scaling "$scaling" --json "$name" > /dev/null 2>> "$run.out"
    done
  done
}

last_stage=$(echo $stages | tr ' ' '\n' | tail -n 1)
n_stages=$(echo $stages | wc -w)

calibrate() {  # seconds a step of the baseline and of + DFA + VDA, and of one scoring
  local c="$abl/calibration" arm
  rm -rf "$c" && mkdir -p "$c"
  for arm in baseline dfa_vda; do
    # shellcheck disable=SC2046
    "$frozen/rcvc_train" --config config/train_metric.yaml --seed "$piece" --out "$c/$arm" \
      --threads "$threads" --max-steps 8 --checkpoint-every 8 --keep-every 0 --log-every 1 \
      --cross-view-warmup 0 $(arm_flags "$arm") > "$c/$arm.out" 2>&1
  done
  local t0 t1
  t0=$(date +%s.%N)
  "$frozen/rcvc_eval" --model "$c/baseline/checkpoint.rcvc" --data build/data/synth \
    --threads "$threads" --median-scaling on --json "$c/eval.json" > /dev/null 2>> "$c/eval.out"
  t1=$(date +%s.%N)
  /usr/bin/python3 - "$c/baseline/log.csv" "$c/dfa_vda/log.csv" "$t0" "$t1" <<'PY'
import statistics, sys
def per_step(path):  # median seconds a step, the first two steps (start-up) left out
    rows = [l.strip().split(",") for l in open(path)]
    i, j = rows[0].index("step"), rows[0].index("seconds")
    r = [(int(x[i]), float(x[j])) for x in rows[1:] if len(x) > j]
    d = [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in zip(r, r[1:]) if s0 >= 2 and s1 > s0]
    return statistics.median(d)
print("%.3f %.3f %.1f" % (per_step(sys.argv[1]), per_step(sys.argv[2]),
                          float(sys.argv[4]) - float(sys.argv[3])))
PY
}

check_time() {  # the rest of the piece against the minutes left
  local times base full ev
  times=$(calibrate) || { echo "ablation.sh: the timing run failed (see $abl/calibration)" >&2; exit 1; }
  read -r base full ev <<< "$times"
  /usr/bin/python3 - "$base" "$full" "$ev" "$minutes" "$warmup" "$last_stage" "$n_stages" \
    "$(step_of "$abl/s$piece/warmup")" \
    "$(for a in $arms; do echo -n "$(step_of "$abl/s$piece/$piece_prefix$a") "; done)" <<'PY'
import sys
base, full, ev, minutes = map(float, sys.argv[1:5])
warmup, last, n_stages, done_w = map(int, sys.argv[5:9])
done = [int(x) for x in sys.argv[9].split()]
# + DFA and + VDA cost about half of what both add; + PC about a fifth of it.
cost = {"baseline": base, "dfa": (base + full) / 2, "vda": (base + full) / 2,
        "dfa_vda": full, "pc": base + 0.2 * (full - base)}
secs = max(0, warmup - done_w) * base
for (arm, t), d in zip(cost.items(), done):
    secs += max(0, last - max(d, warmup)) * t
secs += 5 * n_stages * 6 * ev / 2 * 1.1  # six scorings a checkpoint (synth is the largest)
need = secs / 60
print("ablation.sh: on this machine a step takes %.2f s (baseline) and %.2f s (+ DFA + VDA), "
      "a scoring %.0f s: the rest of the piece needs about %.0f minutes, %.0f are left"
      % (base, full, ev, need, minutes))
sys.exit(0 if need <= minutes else 3)
PY
}

if [ -n "$piece" ]; then
  # The code the piece runs: the frozen binaries' commit (a piece reuses <folder>/bin when
  # an earlier piece froze it there), else the commit now.
  if [ -f "$frozen/commit" ]; then
    commit="$(cat "$frozen/commit")"
  else
    commit="$(git rev-parse HEAD)$(git diff --quiet HEAD -- . ':!docs' || echo ' with changes')"
  fi
  progress "piece: seed $piece, $piece_poses poses, stages $stages, commit $commit"
  if ! check_time; then
    if [ "${RCVC_ABLATION_FORCE:-0}" = 1 ]; then
      progress "piece: it may not end in the time left; RCVC_ABLATION_FORCE=1 runs it anyway"
    else
      progress "piece: stopped before training: it would not end in the time left (--minutes)"
      exit 3
    fi
  fi
fi

# Warm-ups: the first 600 steps every arm of a seed shares.
for seed in $seeds; do
  w="$abl/s$seed/warmup"
  mkdir -p "$abl/s$seed"
  if [ "$(step_of "$w")" -lt "$warmup" ]; then
    progress "warm-up seed $seed: from step $(step_of "$w") to $warmup"
    mkdir -p "$w"
    train "$w" "$seed" "$warmup"
  fi
done

# Constant depth (median-scaled) beside the arms, once per town.
mkdir -p "$abl/constant"
for data in synth unseen val; do
  [ -f "$abl/constant/${data}_median.json" ] ||
    "$frozen/rcvc_eval" --constant --data "build/data/$data" --median-scaling on \
      --json "$abl/constant/${data}_median.json" > /dev/null 2>> "$abl/ablation.err"
done

n_runs=$(( $(echo $seeds | wc -w) * $(echo $arms | wc -w) * $(echo $poses | wc -w) ))
table() {  # build/ablation/table.md from what is scored so far (never stops the runs)
  /usr/bin/python3 scripts/ablation_table.py "$abl" --warmup "$warmup" > "$abl/table.md.tmp" &&
    mv "$abl/table.md.tmp" "$abl/table.md" || true
}
advance() {  # run dir, seed, stage, pose source, arm: trains the run to the stage
  local run="$1" seed="$2" stage="$3" pose="$4" arm="$5"
  # shellcheck disable=SC2046
  if [ "$stage" -le "$df_switch" ]; then
    train "$run" "$seed" "$stage" $(arm_flags "$arm") $(pose_flags "$pose")
  else
    [ "$(step_of "$run")" -lt "$df_switch" ] &&
      train "$run" "$seed" "$df_switch" $(arm_flags "$arm") $(pose_flags "$pose")
    train "$run" "$seed" "$stage" $(arm_flags "$arm") $(pose_flags "$pose") --df-weight -1
  fi
}
for stage in $stages; do
  k=0
  for pose in $poses; do
    for arm in $arms; do
      for seed in $seeds; do
        k=$((k + 1))
        run="$abl/s$seed/$([ "$pose" = dataset ] || echo "${pose}_")$arm"
        if [ ! -d "$run" ]; then  # the arm starts as a copy of its seed's warm-up
          rm -rf "$run.tmp" && cp -r "$abl/s$seed/warmup" "$run.tmp" && mv "$run.tmp" "$run"
          cp "$abl/s$seed/warmup.out" "$run.out" 2> /dev/null || true
        fi
        if [ "$(step_of "$run")" -lt "$stage" ]; then
          progress "stage $stage: $pose poses, $arm seed $seed ($k/$n_runs) from step $(step_of "$run")"
          advance "$run" "$seed" "$stage" "$pose" "$arm"
        fi
        # The scores belong to the checkpoint at this stage: a run already past it (a later
        # stage started) keeps the scores it has.
        [ "$(step_of "$run")" -eq "$stage" ] && evaluate "$run" "$stage"
      done
    done
    table  # this pose source's arms are complete at this stage
  done
  progress "stage $stage: every run scored"
  # Inference cost of each arm's network (the losses are training-only: the same DepthNet).
  first=$(echo $seeds | cut -d' ' -f1)
  {
    echo "Inference, rcvc_info on each arm's seed-$first checkpoint at step $stage (a mid-grey" \
      "image, 2 threads; the fastest of 3 calls of 5 runs each: the machine is shared):"
    echo
    echo "| arm | parameters | ms per frame |"
    echo "|---|---|---|"
    for arm in $arms; do
      info=$(for i in 1 2 3; do
        "$frozen/rcvc_info" --model "$abl/s$first/$arm/checkpoint.rcvc" --threads 2 2>&1; done)
      echo "| $arm | $(echo "$info" | sed -n 's/.*parameters: //p' | head -n 1) |" \
        "$(echo "$info" | sed -n 's/.*: \([0-9.]*\) ms per frame.*/\1/p' | sort -g | head -n 1) |"
    done
  } > "$abl/inference.txt.tmp" && mv "$abl/inference.txt.tmp" "$abl/inference.txt"
  table
done
if [ -n "$piece" ]; then  # the piece's scores, committed (its checkpoints are not)
  mkdir -p docs/ablation
  /usr/bin/python3 scripts/ablation_table.py "$abl" --warmup "$warmup" --seed "$piece" \
    --write-piece "docs/ablation/seed$piece$piece_file.json" --config config/train_metric.yaml \
    --threads "$threads" --df-switch "$df_switch" --commit "$commit" --poses "$piece_poses"
  progress "piece: docs/ablation/seed$piece$piece_file.json written"
fi
progress "done"
exit 0
}
