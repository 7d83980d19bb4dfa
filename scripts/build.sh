#!/usr/bin/env bash
# Builds the package (and its tests when RCVC_BUILD_TESTS=1) in build/ws.
set -euo pipefail
source "$(dirname "$0")/env.sh"
mkdir -p "$RCVC_WS/src"
ln -sfn "$RCVC_ROOT" "$RCVC_WS/src/rcvc_depth"
jobs="${RCVC_JOBS:-$(nproc)}"
catkin_make -C "$RCVC_WS" -j"$jobs" \
  -DPYTHON_EXECUTABLE=/usr/bin/python3 \
  -DCMAKE_BUILD_TYPE="${RCVC_BUILD_TYPE:-Release}" "$@"
