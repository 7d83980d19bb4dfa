#!/usr/bin/env bash
# Soak test: a synthetic drive's bag looped at 10 Hz through the depth and adaptation
# nodelets in one manager (launch/adaptation.launch, fine-tuning on, checkpoints every 25
# steps) for MINUTES (default 30) after a warm-up (2 minutes and the first checkpoint);
# prints the manager's resident memory at start and end (fails at >= 2 % growth), frames
# in vs out and every WARN/ERROR line. Usage: bash bench/soak.sh [MINUTES]
set -euo pipefail
source "$(dirname "$0")/../scripts/env.sh"
set +u
source "$RCVC_WS/devel/setup.bash"
set -u
minutes="${1:-30}"
bin="$RCVC_WS/devel/lib/rcvc_depth"
dir="$RCVC_ROOT/build/soak"
bag="$dir/bags/2026_01_01_drive_0001_sync.bag"
port="${RCVC_SOAK_PORT:-11411}"
export ROS_MASTER_URI="http://localhost:$port"
[ -f "$bag" ] || "$bin/rcvc_synth" --out "$dir" --drives 1 --test-drives 0 --frames 100 --bag >/dev/null
rm -rf "$dir/checkpoints"
roslaunch -p "$port" "$RCVC_ROOT/launch/adaptation.launch" fine_tune:=true \
  checkpoint_dir:="$dir/checkpoints" checkpoint_every:=25 > "$dir/roslaunch.log" 2>&1 &
launch=$!
trap 'kill $launch 2>/dev/null || true; wait $launch 2>/dev/null || true' EXIT
pid=""
for _ in $(seq 60); do
  pid=$(pgrep -f "nodelet manager __name:=depth_manager" | head -1 || true)
  [ -n "$pid" ] && break
  sleep 1
done
[ -n "$pid" ] || { echo "soak: no nodelet manager (see $dir/roslaunch.log)" >&2; exit 1; }
sleep 5
rosbag play -q -l "$bag" > "$dir/rosbag.log" 2>&1 &
play=$!
trap 'kill $play $launch 2>/dev/null || true; wait $launch 2>/dev/null || true' EXIT
set +e
/usr/bin/python3 "$RCVC_ROOT/bench/soak_monitor.py" --pid "$pid" --minutes "$minutes" \
  --warmup "${RCVC_SOAK_WARMUP:-120}" --checkpoint-dir "$dir/checkpoints"
rc=$?
set -e
echo "soak: checkpoints written: $(ls "$dir/checkpoints" 2>/dev/null | wc -l)"
exit $rc
