#!/usr/bin/env bash
# Screenshots `flexblock view` under Xvfb for the README: the X screen as
# xwd sees it (no window manager, so the window's client area at 0,0) goes
# to assets/doc/viewer.png, and is compared with the swapchain image the
# viewer copies before present (the count of differing pixels is printed).
# Extra arguments go to `flexblock view` (default: the built-in demo
# volume, shaded).
#
#   scripts/viewer-screenshot.sh
#   scripts/viewer-screenshot.sh data-cache/ch2bet.nii.gz --tf assets/tf/mri-u8.json --shading
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
for p in x11-apps imagemagick; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get install -y -qq --no-install-recommends x11-apps imagemagick >/dev/null
    break
  fi
done
. scripts/env.sh
cargo build --release -q -p flexblock
out=assets/doc
mkdir -p "$out"
export XDG_RUNTIME_DIR
XDG_RUNTIME_DIR=$(mktemp -d)
display=:$((90 + RANDOM % 100))
Xvfb "$display" -screen 0 800x600x24 -nolisten tcp &
xvfb=$!
trap 'kill $xvfb 2>/dev/null || true; rm -rf "$XDG_RUNTIME_DIR"' EXIT
sleep 1
[ $# -gt 0 ] || set -- --shading
shot="$XDG_RUNTIME_DIR/swapchain.png"
DISPLAY=$display target/release/flexblock view "$@" --size 640x480 \
  --script "shot:$shot,hold:3,quit" &
viewer=$!
for _ in $(seq 600); do [ -s "$shot" ] && break; sleep 0.1; done
[ -s "$shot" ] || { echo "the viewer wrote no screenshot" >&2; exit 1; }
sleep 0.5
xwd -root -display "$display" | convert xwd:- -crop 640x480+0+0 +repage "$out/viewer.png"
differ=$(compare -metric AE "$out/viewer.png" "$shot" null: 2>&1 || true)
wait $viewer
echo "wrote $out/viewer.png (X screen); pixels differing from the swapchain copy: $differ" >&2
