#!/usr/bin/env bash
# The README's main command: plays a synthetic drive's rosbag through the depth nodelet
# (launch/play_bag.launch) and writes, to $RCVC_DEMO_DIR/depth_out/: a KITTI-format depth
# PNG per frame, one PCD of a point cloud, and summary.txt (frames in and out, end-to-end
# latency, depth and cloud error against the synthetic ground truth).
# Model: the shipped metric model (below), otherwise an untrained random-weight
# ResNet-18 ("untrained:640x192"): plumbing and timing only, and the output says so.
set -euo pipefail
source "$(dirname "$0")/env.sh"
set +u  # catkin's setup scripts read unset variables
source "$RCVC_WS/devel/setup.bash"
set -u
bin="$RCVC_WS/devel/lib/rcvc_depth"
demo="${RCVC_DEMO_DIR:-$RCVC_ROOT/build/demo}"
drive="2026_01_01/2026_01_01_drive_0001_sync"
bag="$demo/bags/2026_01_01_drive_0001_sync.bag"
out="$demo/depth_out"
if [ ! -f "$bag" ]; then
  "$bin/rcvc_synth" --out "$demo" --drives 1 --test-drives 0 --frames 50 --bag
fi

# RCVC_DEMO_MODEL=metric (default): models/default_metric.rcvc (known-pose trained, metres)
# with scale_mode none; RCVC_DEMO_MODEL=relative: models/default.rcvc (PoseNet trained,
# relative depth) with scale_mode camera_height. RCVC_DEMO_SCALE overrides the scale mode.
kind="${RCVC_DEMO_MODEL:-metric}"
case "$kind" in
  metric) file="$RCVC_ROOT/models/default_metric.rcvc"; default_scale=none ;;
  relative) file="$RCVC_ROOT/models/default.rcvc"; default_scale=camera_height ;;
  *) echo "demo: RCVC_DEMO_MODEL must be metric or relative, not '$kind'" >&2; exit 2 ;;
esac
scale_mode="${RCVC_DEMO_SCALE:-$default_scale}"
if [ -f "$file" ]; then
  model="$file"
  note="$model (the shipped $kind default, scale_mode $scale_mode)"
else
  model="untrained:640x192"
  note="NO TRAINED MODEL YET: untrained random-weight ResNet-18 640x192, so the depth and its errors mean nothing (plumbing and timing only)"
fi
echo "demo: model: $note"
standalone=false
if [ ! -x /usr/lib/nodelet/nodelet ]; then  # Debian's libnodeletlib-tools
  echo "demo: no nodelet manager binary (libnodeletlib-tools): running depth_node instead"
  standalone=true
fi
rm -rf "$out"
mkdir -p "$out"
# The launch ends when depth_recorder has written the summary;
# its full log goes to roslaunch.log, warnings and errors are shown here.
roslaunch -p "${RCVC_DEMO_PORT:-11311}" "$RCVC_ROOT/launch/play_bag.launch" \
  bag:="$bag" model:="$model" model_note:="$note" \
  rate:="${RCVC_DEMO_RATE:-0.5}" scale_mode:="$scale_mode" \
  output_size:=input delay:=5 standalone:="$standalone" record_dir:="$out" \
  groundtruth_dir:="$demo/$drive/proj_depth/groundtruth/image_02" > "$out/roslaunch.log" 2>&1 || true
grep -oE "\[ (WARN|ERROR|FATAL)\].*" "$out/roslaunch.log" | sed 's/\x1b\[[0-9;]*m//g' || true
[ -f "$out/summary.txt" ] || { echo "demo: no summary written (see $out/roslaunch.log)" >&2; exit 1; }
cat "$out/summary.txt"
