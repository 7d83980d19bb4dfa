#!/usr/bin/env bash
# The README's main command. Until the depth nodelet and a shipped model exist, it
# reports what the build has and runs the depth network on a real KITTI frame.
set -euo pipefail
source "$(dirname "$0")/env.sh"
bin="$RCVC_WS/devel/lib/rcvc_depth"
image="$RCVC_ROOT/../shared/data/real/monodepth2_sample/test_image.jpg"
args=()
[ -f "$image" ] && args+=(--image "$image")
[ -f "$RCVC_ROOT/models/default.rcvc" ] && args+=(--model "$RCVC_ROOT/models/default.rcvc")
"$bin/rcvc_info" "${args[@]}"
