# Sourced by the build/test/demo scripts: ROS tools need Debian's python.
export PATH="/usr/bin:$PATH"
RCVC_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RCVC_WS="${RCVC_WS:-$RCVC_ROOT/build/ws}"
export RCVC_ROOT RCVC_WS
