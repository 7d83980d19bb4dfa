#!/usr/bin/env bash
# Builds the package (and its tests when RCVC_BUILD_TESTS=1) in build/ws.
set -euo pipefail
source "$(dirname "$0")/env.sh"
mkdir -p "$RCVC_WS/src"
# The workspace's package is a folder of links to the repository's top-level entries, all
# but build/: a link to the repository itself would contain build/ws/src/rcvc_depth again,
# and roslaunch's and rosrun's walk of the package would loop ("multiple files named
# depth.launch", 40 paths through the loop).
pkg="$RCVC_WS/src/rcvc_depth"
if [ -L "$pkg" ]; then rm "$pkg"; fi
mkdir -p "$pkg"
for f in "$pkg"/*; do
  if [ -L "$f" ] && [ ! -e "$f" ]; then rm "$f"; fi  # an entry the repository no longer has
done
for f in "$RCVC_ROOT"/*; do
  [ "$(basename "$f")" = build ] || ln -sfn "$f" "$pkg/$(basename "$f")"
done
# One build at a time in the workspace: a second catkin_make waits for the first.
exec 9> "$RCVC_WS/.build.lock"
flock 9
jobs="${RCVC_JOBS:-$(nproc)}"
catkin_make -C "$RCVC_WS" -j"$jobs" \
  -DPYTHON_EXECUTABLE=/usr/bin/python3 \
  -DCMAKE_BUILD_TYPE="${RCVC_BUILD_TYPE:-Release}" "$@"
