#!/usr/bin/env bash
# The GPU tracer against the CPU tracer on the same frames (issue #11; a
# benchmark, not a test): `flexblock trace --gpu --compare-cpu` on the
# volume scene and the three asset scenes (SCENES="..." to choose) at 2³
# and 3³ cells, residency 1, 2 and 4 cells, a few
# frames of the orbit each. Per frame: GPU and CPU seconds, rays per
# second, fetches under max-work and cell-tree scheduling, the bound, and
# whether images, picks, fetches and trees agree.
#
#   cargo build --release -p flexblock && benches/trace_gpu.sh [FRAMES] [SIZE]
#   -> out/bench/trace_gpu.jsonl (one line per frame, with the case)
set -euo pipefail
frames=${1:-3}
size=${2:-128x128}
here=$(cd "$(dirname "$0")" && pwd)
fb=${FLEXBLOCK:-$here/../target/release/flexblock}
out=$here/../out/bench/trace_gpu.jsonl
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$(dirname "$out")"
: > "$out"
# One readable line per frame on the terminal.
summary='
import json, sys
for line in sys.stdin:
    r = json.loads(line)
    c = r["cpu"]
    rays = sum(r["rays"].values())
    cpu_rays = sum(c["rays"].values())
    same = c["picks_and_fetches_equal"] and c["cell_tree_equal"]
    print("cells %d^3 K=%d frame %d: gpu %.3f s (%.0f k rays/s), cpu %.3f s (%.0f k rays/s), "
          "fetches max-work %s cell-tree %s bound %s, rmse %.1e, same %s" % (
              r["cells"], r["capacity"], r["frame"], r["gpu_seconds"],
              rays / r["gpu_seconds"] / 1e3, c["seconds"], cpu_rays / c["seconds"] / 1e3,
              r["fetches_max_work"], r["fetches_cell_tree"], r["fetch_bound"], c["rmse"], same))
'
for name in ${SCENES:-demo-volume lake tunnel head-mirrors}; do
    scene=$here/../assets/scenes/$name.toml
    for cells in 2 3; do
        for k in 1 2 4; do
            echo -n "$name: "
            "$fb" trace "$scene" --gpu --compare-cpu --compare-schedulers --frames "$frames" --size "$size" \
                --cells "$cells" --capacity "$k" --json --output "$tmp" 2>/dev/null |
                sed 's/^{/{"scene":"'"$name"'","cells":'"$cells"',"capacity":'"$k"',/' |
                tee -a "$out" | python3 -c "$summary"
        done
    done
done
