#!/usr/bin/env bash
# Steps per second of rcvc_train for 1 process vs 2 local ranks (c10d/Gloo over
# loopback), the same per-rank batch and one torch thread per rank; also 1 process with
# 2 threads (the same cores used the other way). Prints a Markdown table.
#   bench/bench_distributed.sh [steps (default 20)]
# Data: a 1-drive rcvc_synth sequence at 320x96 in build/bench/dist_data (made if missing).
set -euo pipefail
source "$(dirname "$0")/../scripts/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
steps="${1:-20}"
warm=3
work="$RCVC_ROOT/build/bench/dist"
data="$RCVC_ROOT/build/bench/dist_data"
if [ ! -f "$data/splits/synthetic/train_files.txt" ]; then
  "$bin/rcvc_synth" --out "$data" --drives 1 --test-drives 0 --frames 40 --width 320 \
    --height 96 > /dev/null
fi
common=(--data "$data" --width 320 --height 96 --batch-size 2 --workers 1
        --max-steps "$((steps + warm))" --checkpoint-every 100000)
rate() {  # steps per second after the warm-up steps, from rank 0's log.csv
  awk -F, -v w="$warm" 'NR == w + 2 { t0 = $12; s0 = $1 } END { print ($1 - s0) / ($12 - t0) }' \
    "$1/log.csv"
}
rm -rf "$work"
"$bin/rcvc_train" "${common[@]}" --threads 1 --out "$work/p1t1" > /dev/null
"$bin/rcvc_train" "${common[@]}" --threads 2 --out "$work/p1t2" > /dev/null
RCVC_RANK_THREADS=1 "$RCVC_ROOT/scripts/train_distributed.sh" 2 "${common[@]}" \
  --out "$work/p2t1" > /dev/null
r1=$(rate "$work/p1t1")
r2=$(rate "$work/p1t2")
rd=$(rate "$work/p2t1")
echo "rcvc_train at 320x96, DFA + VDA, batch 2 per rank, $steps steps after $warm ($(nproc) cores)"
echo
echo "| setup | steps/s | snippets/s | vs 1 process, 1 thread |"
echo "|---|---|---|---|"
awk -v a="$r1" -v b="$r2" -v c="$rd" 'BEGIN {
  printf "| 1 process, 1 thread | %.3f | %.2f | 1.00x |\n", a, 2 * a
  printf "| 1 process, 2 threads | %.3f | %.2f | %.2fx |\n", b, 2 * b, b / a
  printf "| 2 ranks, 1 thread each (global batch 4) | %.3f | %.2f | %.2fx snippets/s |\n", c, 4 * c, 2 * c / a
}'
