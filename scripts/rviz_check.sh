#!/usr/bin/env bash
# Checks that rviz shows the depth: plays the demo bag through the depth nodelet (the
# launch files' default, metric model) with rviz under Xvfb (rviz in the camera's
# namespace: the config's topics are relative), saves a screenshot outside the repository and fails when
# rviz logs an error or dies, or when no point of the cloud is drawn in the 3-D view: the
# check runs a copy of rviz/depth.rviz whose cloud is flat magenta and counts magenta
# pixels. Installs rviz and Xvfb on demand (apt, as root / sudo).
#   bash scripts/rviz_check.sh [SCREENSHOT.png]     (default /tmp/rcvc_rviz_check/depth_rviz.png)
set -euo pipefail
source "$(dirname "$0")/env.sh"
shot="${1:-/tmp/rcvc_rviz_check/depth_rviz.png}"
mkdir -p "$(dirname "$shot")"
log="$(dirname "$shot")/rviz_check.log"

need=()
for p in rviz xvfb xauth x11-apps python3-pil; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "rviz_check: installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" > /dev/null
fi

set +u
source "$RCVC_WS/devel/setup.bash"
set -u
demo="${RCVC_DEMO_DIR:-$RCVC_ROOT/build/demo}"
bag="$demo/bags/2026_01_01_drive_0001_sync.bag"
[ -f "$bag" ] || "$RCVC_WS/devel/lib/rcvc_depth/rcvc_synth" --out "$demo" --drives 1 \
  --test-drives 0 --frames 50 --bag
model="$RCVC_ROOT/models/default_metric.rcvc"
port="${RCVC_RVIZ_PORT:-$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}"
config="$(dirname "$shot")/depth_check.rviz"
# The user's config, the cloud in one colour nothing else on screen has.
/usr/bin/python3 - "$RCVC_ROOT/rviz/depth.rviz" "$config" <<'PY'
import sys
text = open(sys.argv[1]).read()
old = "      Color Transformer: RGB8\n"
assert old in text, "rviz/depth.rviz: no RGB8 cloud display"
text = text.replace(old, "      Color Transformer: FlatColor\n      Color: 255; 0; 255\n", 1)
open(sys.argv[2], "w").write(text)
PY
standalone=false
[ -x /usr/lib/nodelet/nodelet ] || standalone=true  # no manager binary: depth_node

# Inside xvfb-run: launch, let rviz draw a few frames, grab the root window, stop.
LIBGL_ALWAYS_SOFTWARE=1 xvfb-run -a -s "-screen 0 1280x800x24 +extension GLX +render -noreset" bash -c '
  roslaunch -p "$1" "$2/launch/play_bag.launch" bag:="$3" model:="$4" rviz:=true rate:=0.5 \
    standalone:="$6" rviz_config:="$7" &
  launch=$!
  sleep "${RCVC_RVIZ_WAIT:-40}"
  xwd -root -silent > "$5.xwd"
  kill -INT $launch; wait $launch || true
' rviz_check "$port" "$RCVC_ROOT" "$bag" "$model" "$shot" "$standalone" "$config" > "$log" 2>&1 || true

/usr/bin/python3 - "$shot" <<'PY'
# xwd (X Window Dump, 24 or 32 bits per pixel ZPixmap as Xvfb writes it) -> PNG.
import struct, sys
import numpy as np
from PIL import Image
shot = sys.argv[1]
raw = open(shot + ".xwd", "rb").read()
h = struct.unpack(">25I", raw[:100])
header_size, width, height, byte_order, bpp, bpl, ncolors = h[0], h[4], h[5], h[7], h[11], h[12], h[19]
if bpp not in (24, 32):
    sys.exit(f"rviz_check: unexpected xwd with {bpp} bits per pixel")
n = bpp // 8
start = header_size + 12 * ncolors
px = np.frombuffer(raw[start:start + bpl * height], np.uint8).reshape(height, bpl)[:, :n * width]
px = px.reshape(height, width, n)
rgb = px[:, :, [2, 1, 0]] if byte_order == 0 else px[:, :, [n - 3, n - 2, n - 1]]
Image.fromarray(np.ascontiguousarray(rgb)).save(shot)
gray = rgb.mean(axis=2)
r, g, b = (rgb[:, :, i].astype(int) for i in range(3))
magenta = int(((r > 200) & (b > 200) & (g < 80)).sum())
print(f"rviz_check: screenshot {shot} ({width}x{height}, mean {gray.mean():.1f}, "
      f"std {gray.std():.1f}); cloud pixels (magenta) {magenta}")
open(shot + ".cloud_pixels", "w").write(str(magenta))
PY
rm -f "$shot.xwd"

errors=$(grep -E "\[ERROR\]|\[FATAL\]|rviz.*(has died|process has died)" "$log" | grep -i -E "rviz|ogre|plugin|display" || true)
if ! grep -q "rviz" "$log"; then
  echo "rviz_check: rviz never started (see $log)" >&2
  exit 1
fi
if [ -n "$errors" ]; then
  echo "rviz_check: rviz reported errors (full log: $log):" >&2
  echo "$errors" >&2
  exit 1
fi
cloud=$(cat "$shot.cloud_pixels")
rm -f "$shot.cloud_pixels"
if [ "$cloud" -lt "${RCVC_RVIZ_MIN_CLOUD_PIXELS:-2000}" ]; then
  echo "rviz_check: the 3-D view shows no depth cloud ($cloud magenta pixels; see $shot, $log)" >&2
  exit 1
fi
echo "rviz_check: rviz loaded rviz/depth.rviz without errors and drew the cloud ($cloud pixels; log: $log)"
