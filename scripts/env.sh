# Sourced by the build/test/demo scripts: ROS tools need Debian's python.
export PATH="/usr/bin:$PATH"
RCVC_ROOT="$(cd "$(dirname "$(readlink -f "${BASH_SOURCE[0]}")")/.." && pwd)"  # the repository, also when sourced through build/ws/src/rcvc_depth
RCVC_WS="${RCVC_WS:-$RCVC_ROOT/build/ws}"
export RCVC_ROOT RCVC_WS
# Idle OpenMP threads sleep instead of spinning (LibTorch on a shared 2-core machine).
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
