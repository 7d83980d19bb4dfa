#!/usr/bin/env bash
# The README's main command. Until the depth nodelet and a shipped model exist, it
# renders a short synthetic drive (KITTI layout + rosbag), shows what the bag holds,
# and runs the depth network on a real KITTI frame.
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
demo="$RCVC_ROOT/build/demo"
bag="$demo/bags/2026_01_01_drive_0001_sync.bag"
if [ ! -f "$bag" ]; then
  "$bin/rcvc_synth" --out "$demo" --drives 1 --test-drives 0 --frames 50 --bag
fi
rosbag info "$bag"
image="$RCVC_ROOT/../shared/data/real/monodepth2_sample/test_image.jpg"
args=()
[ -f "$image" ] && args+=(--image "$image")
[ -f "$RCVC_ROOT/models/default.rcvc" ] && args+=(--model "$RCVC_ROOT/models/default.rcvc")
"$bin/rcvc_info" "${args[@]}"
