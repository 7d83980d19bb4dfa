#!/usr/bin/env bash
# Builds and runs every test through catkin (gtest + rostest), prints the
# runner's summary and a final "tests: N passed, N failed" line; exits non-zero
# on any failure or when no test ran.
set -euo pipefail
source "$(dirname "$0")/env.sh"
results="$RCVC_WS/build/test_results/rcvc_depth"
rm -rf "$results"
bash "$RCVC_ROOT/scripts/build.sh" tests
# The install space: test_install builds a downstream package against it and launches
# the package from it by name.
catkin_make -C "$RCVC_WS" install -DPYTHON_EXECUTABLE=/usr/bin/python3 > "$RCVC_WS/install.log" 2>&1 ||
  { tail -30 "$RCVC_WS/install.log"; echo "run_tests: catkin_make install failed" >&2; exit 1; }
# run_tests returns 0 even when a test fails: the summary below judges.
catkin_make -C "$RCVC_WS" -j1 run_tests -DPYTHON_EXECUTABLE=/usr/bin/python3 || true
# catkin's own summary first, then an exact per-case count (its closing line).
catkin_test_results --all "$results" || true
/usr/bin/python3 "$RCVC_ROOT/scripts/summarize_tests.py" "$results"
