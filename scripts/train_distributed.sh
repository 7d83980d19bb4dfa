#!/usr/bin/env bash
# Data-parallel rcvc_train on this machine: N local ranks over loopback (c10d, Gloo).
#   scripts/train_distributed.sh N [rcvc_train options ...]
# e.g. scripts/train_distributed.sh 2 --config config/train_default.yaml --out build/train/dp
# Each rank gets RCVC_RANK_THREADS torch threads (default: cores / N, at least 1) and the
# per-rank --batch-size (the global batch is N times it). Rank 0 prints, logs and writes
# checkpoints; ranks 1.. write their output to build/train/rank_<r>.log. If a rank fails,
# the others are stopped and the script exits with that rank's status. Ctrl-C reaches
# every rank: they stop after the same step and rank 0 saves a checkpoint.
# Several machines: run rcvc_train on each with --world-size, --rank and --master
# HOST:PORT of rank 0 (see README, "Training on several processes or machines").
set -euo pipefail
source "$(dirname "$0")/env.sh"
if [ $# -lt 1 ] || ! [[ "$1" =~ ^[0-9]+$ ]] || [ "$1" -lt 1 ]; then
  echo "usage: $0 N [rcvc_train options ...]" >&2
  exit 2
fi
n="$1"
shift
bin="$RCVC_WS/devel/lib/rcvc_depth/rcvc_train"
port="${MASTER_PORT:-$((29500 + RANDOM % 1000))}"
threads="${RCVC_RANK_THREADS:-$(( $(nproc) / n > 0 ? $(nproc) / n : 1 ))}"
logs="$RCVC_ROOT/build/train"
mkdir -p "$logs"
pids=()
for ((r = 0; r < n; r++)); do
  if [ "$r" -eq 0 ]; then
    WORLD_SIZE="$n" RANK="$r" MASTER_ADDR=127.0.0.1 MASTER_PORT="$port" \
      "$bin" --threads "$threads" "$@" &
  else
    WORLD_SIZE="$n" RANK="$r" MASTER_ADDR=127.0.0.1 MASTER_PORT="$port" \
      "$bin" --threads "$threads" "$@" > "$logs/rank_$r.log" 2>&1 &
  fi
  pids+=("$!")
done
trap 'kill -INT "${pids[@]}" 2>/dev/null || true' INT TERM
status=0
remaining=("${pids[@]}")
while [ ${#remaining[@]} -gt 0 ]; do
  next=()
  for p in "${remaining[@]}"; do
    if kill -0 "$p" 2>/dev/null; then
      next+=("$p")
      continue
    fi
    set +e
    wait "$p"
    s=$?
    set -e
    if [ "$s" -ne 0 ] && [ "$status" -eq 0 ]; then
      status="$s"
      echo "train_distributed: a rank exited with status $s; stopping the others" >&2
      kill "${pids[@]}" 2>/dev/null || true
    fi
  done
  remaining=("${next[@]+"${next[@]}"}")
  if [ ${#remaining[@]} -gt 0 ]; then sleep 1; fi
done
exit "$status"
