#!/usr/bin/env bash
# The adaptation curve on the real KITTI clips: rcvc_adapt from the shipped metric model on
# each clip (../shared/data/real/kitti_odometry_clip1, clip2), looping it (--passes), a
# checkpoint every EVERY kept updates; the model before adapting and every checkpoint
# scored by rcvc_eval on the three KITTI frames with LiDAR (kitti_object, --crop none,
# median-scaled and in metres). Writes docs/adaptation/curve_NAME.csv (clip, step, windows,
# frames seen, seconds of driving at 10 Hz, minutes of adaptation, the two abs_rel) and,
# with scripts/plot_curve.py, docs/adaptation/curve_NAME.png.
#   bash scripts/adaptation_curve.sh NAME EVERY [rcvc_adapt flags ...]
#   e.g. bash scripts/adaptation_curve.sh defaults 20 --passes 6
# Threads: RCVC_THREADS (default 2). Clips: RCVC_CLIPS (default "clip1 clip2").
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
name="$1" every="$2"
shift 2
threads="${RCVC_THREADS:-2}"
real="$RCVC_ROOT/../shared/data/real"
work="$RCVC_ROOT/build/adapt_curve/$name"
csv="$RCVC_ROOT/docs/adaptation/curve_$name.csv"
mkdir -p "$work" "$(dirname "$csv")"
source "$RCVC_ROOT/scripts/train_lib.sh"
score() { kitti_object_abs_rel "$1" "$2" "$work/score.json"; }  # model, on|off
model="$RCVC_ROOT/models/default_metric.rcvc"
before="$(score "$model" on),$(score "$model" off)"
echo "clip,step,windows,frames,driving_s,adapt_min,abs_rel_median_scaled,abs_rel_metres" > "$csv.tmp"
for clip in ${RCVC_CLIPS:-clip1 clip2}; do
  dir="$work/$clip"
  rm -rf "$dir" && mkdir -p "$dir"
  "$bin/rcvc_adapt" --model "$model" --drive "$real/kitti_odometry_$clip" --fine-tune \
    --threads "$threads" --checkpoint-dir "$dir" --checkpoint-every "$every" "$@" \
    > "$dir.log" 2>&1
  echo "$clip,0,0,0,0,0,$before" >> "$csv.tmp"
  # rcvc_adapt's "checkpoint PATH after window W (pass P, frame F) at T s" lines.
  n=$(find "$real/kitti_odometry_$clip/image_0" -name '*.png' | wc -l)
  grep '^checkpoint ' "$dir.log" | tr -d '(),' | while read -r _ f _ _ windows _ pass _ frame _ secs _; do
    step=$(basename "$f" | sed -n 's/^[^0-9]*\([0-9]\{8\}\)_.*/\1/p')
    frames=$((pass * n + frame + 2))  # the window's last frame is frame + 1
    line="$clip,$((10#$step)),$windows,$frames,$(awk -v n="$frames" 'BEGIN {printf "%.1f", n / 10}')"
    line="$line,$(awk -v t="$secs" 'BEGIN {printf "%.2f", t / 60}'),$(score "$f" on),$(score "$f" off)"
    echo "$line" >> "$csv.tmp"
  done
done
mv "$csv.tmp" "$csv"
/usr/bin/python3 "$RCVC_ROOT/scripts/plot_curve.py" "$csv" "${csv%.csv}.png"
cat "$csv"
