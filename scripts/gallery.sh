#!/usr/bin/env bash
# Remakes the README's gallery (assets/doc/gallery/*.png) from the data
# scripts/fetch-data.sh fetches, with the release build:
#   ch2.png          the ch2 MRI head ray cast from bricks (shaded, mri-u8)
#   lake.png, tunnel.png, head-mirrors.png   the three ray-traced scenes
#   partition.png    `partition --report`: max data per node by method
#   nodes.png        `render --nodes 8 --node-colours`: each node's cells tinted
#   viewer.png       `flexblock view` with its panel (Xvfb, the swapchain copy)
# Takes a few minutes on 2 cores (the traced scenes are CPU frames).
#
#   scripts/gallery.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/fetch-data.sh
. scripts/env.sh
cargo build --release -q -p flexblock
fb=target/release/flexblock
out=assets/doc/gallery
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$out"
export FLEXBLOCK_VALIDATION=0

echo "gallery: ch2 ray cast" >&2
if [ ! -s "$out/ch2.png" ] || [ "${GALLERY_ALL:-1}" = 1 ]; then
  $fb render data-cache/ch2.nii.gz --tf assets/tf/mri-u8.json --shading --size 480x480 \
    --output "$work/ch2.exr" >/dev/null
  cp "$work/ch2.png" "$out/ch2.png"
fi

for scene in lake tunnel head-mirrors; do
  echo "gallery: ray traced $scene" >&2
  # Frames go to OUTPUT/SCENE/frame_NNN.*.
  $fb trace "assets/scenes/$scene.toml" --frames 1 --output "$work/trace" >/dev/null
  cp "$work/trace/$scene/frame_000.png" "$out/$scene.png"
done

echo "gallery: partition report and node colours (ch2 store)" >&2
$fb prep data-cache/ch2.nii.gz --out "$work/ch2.store" --threshold 60:255 --seed 90,130,90 \
  --memory 256M >/dev/null
$fb partition --store "$work/ch2.store" --nodes 16 --method all --report "$work/report" >/dev/null
cp "$work/report/max-data-per-node.png" "$out/partition.png"
$fb render --store "$work/ch2.store" --nodes 8 --node-colours --tf assets/tf/mri-u8.json \
  --shading --size 480x480 --output "$work/nodes.exr" >/dev/null
cp "$work/nodes.png" "$out/nodes.png"

echo "gallery: the viewer with its panel" >&2
export XDG_RUNTIME_DIR="$work/xdg"
mkdir -p "$XDG_RUNTIME_DIR"
xvfb-run -a -s "-screen 0 900x700x24" $fb view --store "$work/ch2.store" \
  --tf assets/tf/mri-u8.json --shading --size 880x640 \
  --script "shot-ui:$out/viewer.png,quit" >/dev/null
ls -l "$out" >&2
