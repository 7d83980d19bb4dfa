#!/usr/bin/env bash
# The speed table of issue 8 (docs/speed.md): C++ against PyTorch on the same frames and
# weights, all rows measured in this one run. Needs a build (scripts/build.sh) with the
# bench_speed target; extra arguments go to bench/speed_table.py (--threads N,
# --rounds R, --json OUT.json, --skip forward,deform,vda,train, --model M.rcvc).
#
#   bash bench/speed_table.sh
#   RCVC_WS=/path/to/ws bash bench/speed_table.sh --json /tmp/speed.json
set -euo pipefail
source "$(dirname "$0")/../scripts/env.sh"
set +u  # catkin's setup scripts read unset variables (roslaunch for the nodelet row)
source "$RCVC_WS/devel/setup.bash"
set -u
bin="$RCVC_WS/devel/lib/rcvc_depth/bench_speed"
if [[ ! -x "$bin" ]]; then
  echo "speed_table: $bin not found; build it: RCVC_WS=$RCVC_WS bash scripts/build.sh bench_speed" >&2
  exit 2
fi
# bench_speed (like every program of ours, through prepare_process) keeps freed memory in
# the process instead of returning it to the kernel; give the PyTorch side the same glibc
# malloc settings so that the ratios compare the forward code, not the allocator.
export MALLOC_MMAP_THRESHOLD_=$((1 << 30)) MALLOC_TRIM_THRESHOLD_=$((1 << 30))
# ONNX Runtime (CPU), a benchmark-only dependency: the npm package's CPU libraries, without
# its install script (which would download a GPU build). No npm or no network: no column.
ort_dir="$RCVC_ROOT/build/ort"
ort=()
if [[ ! -d "$ort_dir/node_modules/onnxruntime-node" ]] && command -v npm > /dev/null; then
  mkdir -p "$ort_dir"
  (cd "$ort_dir" && npm install --ignore-scripts --no-audit --no-fund onnxruntime-node@1.20.1) ||
    echo "speed_table: could not install onnxruntime-node: no ONNX Runtime rows" >&2
fi
if [[ -d "$ort_dir/node_modules/onnxruntime-node" ]] && command -v node > /dev/null; then
  ort=(--ort "$ort_dir")
fi
exec /usr/bin/python3 "$RCVC_ROOT/bench/speed_table.py" --bench "$bin" "${ort[@]}" "$@"
