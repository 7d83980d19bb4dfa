#!/usr/bin/env bash
# Builds and runs every test through catkin (gtest + rostest), prints the
# runner's summary and a final "N passed, N failed" line; exits non-zero on
# any failure.
set -euo pipefail
source "$(dirname "$0")/env.sh"
results="$RCVC_WS/build/test_results/rcvc_depth"
rm -rf "$results"
bash "$RCVC_ROOT/scripts/build.sh" tests
# run_tests itself returns 0 even when a test fails; catkin_test_results judges.
catkin_make -C "$RCVC_WS" -j1 run_tests -DPYTHON_EXECUTABLE=/usr/bin/python3 || true
set +e
summary=$(catkin_test_results --all "$results")
status=$?
set -e
echo "$summary"
line=$(echo "$summary" | grep -E '^Summary:' | tail -n1)
total=$(echo "$line" | sed -E 's/.*Summary: ([0-9]+) tests.*/\1/')
errors=$(echo "$line" | sed -E 's/.* ([0-9]+) errors.*/\1/')
failures=$(echo "$line" | sed -E 's/.* ([0-9]+) failures.*/\1/')
skipped=$(echo "$line" | sed -E 's/.* ([0-9]+) skipped.*/\1/')
if [ -z "$line" ] || [ "$total" -eq 0 ]; then
  echo "run_tests: no test results found in $results" >&2
  exit 1
fi
echo "tests: $((total - errors - failures - skipped)) passed, $((errors + failures)) failed, $skipped skipped"
exit $status
