#!/usr/bin/env bash
# The round trips of a frame on a real GPU (issue #26; a benchmark, not a
# test): per case, one JSON line with the frame's submissions, host waits,
# host-blocked ms, GPU ms and frame ms (medians over the frames after the
# first; the first frame's figures under "first"), for
#
#   resident   an orbit over a store that fits the pool (every brick
#              resident after the first frame),
#   multipass  the same store through a small pool (--device-memory):
#              every frame streams bricks in several passes,
#   lake, tunnel, head-mirrors   the GPU tracer's three scenes.
#
# It needs only a prebuilt release binary (no shaderc, no Rust on the GPU
# machine), python3 and a Vulkan driver; it generates its store (the
# built-in demo volume, at most ~450 MB) and probes the device first. It
# runs in under 8 minutes on a discrete GPU; --quick is a small version
# that runs on lavapipe in the README's test command.
#
#   cargo build --release -p flexblock && benches/gpu.sh [--quick]
#   FLEXBLOCK=/path/to/flexblock OUT=DIR benches/gpu.sh
#   DEMO=256 SIZE=512x512 FRAMES=8 POOL=8M TRACE_SIZE=256x256 TRACE_FRAMES=3 \
#       benches/gpu.sh        (any of the sizes, e.g. for a lavapipe run)
#   -> one JSON line per case on stdout, also in $OUT/gpu.jsonl
set -euo pipefail
quick=0
case "${1:-}" in
    --quick) quick=1 ;;
    "") ;;
    -h | --help)
        sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
    *)
        echo "gpu.sh: unknown argument '$1' (use --quick or nothing)" >&2
        exit 2
        ;;
esac
here=$(cd "$(dirname "$0")" && pwd)
fb=${FLEXBLOCK:-$here/../target/release/flexblock}
out=${OUT:-$here/../out/bench}
if [[ ! -x $fb ]]; then
    echo "gpu.sh: no flexblock binary at $fb (cargo build --release -p flexblock, or FLEXBLOCK=...)" >&2
    exit 1
fi
command -v python3 >/dev/null || {
    echo "gpu.sh: python3 is needed to summarise the frames" >&2
    exit 1
}
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if ((quick)); then
    demo=96 size=96x96 frames=4 pool=512K trace_size=48x48 trace_frames=2
else
    demo=768 size=1024x1024 frames=24 pool=96M trace_size=256x256 trace_frames=6
fi
# Each can be set from the environment (DEMO=256 SIZE=512x512 ...).
demo=${DEMO:-$demo} size=${SIZE:-$size} frames=${FRAMES:-$frames} pool=${POOL:-$pool}
trace_size=${TRACE_SIZE:-$trace_size} trace_frames=${TRACE_FRAMES:-$trace_frames}
export FLEXBLOCK_VALIDATION=${FLEXBLOCK_VALIDATION:-0}

# The device first: a tiny render names it (and fails clearly without one).
if ! "$fb" render --demo-size 8 --size 8x8 --output "$tmp/probe.exr" --json >"$tmp/probe.json" 2>"$tmp/probe.err"; then
    echo "gpu.sh: no usable Vulkan device:" >&2
    cat "$tmp/probe.err" >&2
    exit 1
fi
device=$(python3 -c 'import json,sys; print([json.loads(l) for l in open(sys.argv[1])][-1]["device"])' "$tmp/probe.json")
echo "gpu.sh: device '$device'$( ((quick)) && echo ", quick run")" >&2

"$fb" prep --demo-size "$demo" --nonzero --out "$tmp/demo.store" >/dev/null 2>"$tmp/prep.err" || {
    cat "$tmp/prep.err" >&2
    exit 1
}

# Summarises a command's --json frame lines into one case line.
summarise() {
    python3 - "$1" "$2" "$device" <<'EOF'
import json, statistics, sys
case, path, device = sys.argv[1], sys.argv[2], sys.argv[3]
rows = []
for line in open(path):
    r = json.loads(line)
    if "frame" not in r:
        continue
    s = r.get("stats", r)
    gpu = s.get("gpu_ms")
    frame = s.get("interval_ms", s.get("frame_ms"))
    if frame is None and "gpu_seconds" in r:
        # The tracer: its wall time per frame (host scheduling included).
        frame = r["gpu_seconds"] * 1e3
    rows.append({
        "submissions": s["submissions"], "host_waits": s["host_waits"],
        "host_wait_reasons": s["host_wait_reasons"],
        "host_blocked_ms": s["host_blocked_ms"], "gpu_ms": gpu, "frame_ms": frame,
        "passes": s.get("passes"),
    })
if not rows:
    sys.exit("gpu.sh: %s printed no frames" % case)
steady = rows[1:] or rows
def med(k):
    v = [r[k] for r in steady if r[k] is not None]
    return statistics.median(v) if v else None
reasons = {}
for r in steady:
    for k, v in r["host_wait_reasons"].items():
        reasons[k] = reasons.get(k, 0) + v
print(json.dumps({
    "case": case, "device": device, "frames": len(rows),
    "submissions": med("submissions"), "host_waits": med("host_waits"),
    "host_blocked_ms": med("host_blocked_ms"), "gpu_ms": med("gpu_ms"),
    "frame_ms": med("frame_ms"), "passes": med("passes"),
    "host_wait_reasons_total": reasons, "first": rows[0],
}))
EOF
}

run_case() {
    local case=$1
    shift
    if ! "$@" >"$tmp/$case.jsonl" 2>"$tmp/$case.err"; then
        echo "gpu.sh: case $case failed: $*" >&2
        cat "$tmp/$case.err" >&2
        exit 1
    fi
    summarise "$case" "$tmp/$case.jsonl"
}

{
    run_case resident "$fb" render --store "$tmp/demo.store" --size "$size" \
        --frames "$frames" --orbit-deg 3 --output "$tmp/resident.exr" --json
    run_case multipass "$fb" render --store "$tmp/demo.store" --size "$size" \
        --device-memory "$pool" --frames "$((frames / 2 > 2 ? frames / 2 : 3))" --orbit-deg 3 \
        --output "$tmp/multipass.exr" --json
    # head-mirrors samples a real MRI head (data-cache/brainsmall.den):
    # fetched once by scripts/fetch-data.sh where packages can be had.
    if [[ ! -s $here/../data-cache/brainsmall.den ]]; then
        FLEXBLOCK_DATA= bash "$here/../scripts/fetch-data.sh" >/dev/null 2>&1 || true
    fi
    for scene in lake tunnel head-mirrors; do
        if [[ $scene == head-mirrors && ! -s $here/../data-cache/brainsmall.den ]]; then
            echo "gpu.sh: head-mirrors skipped: data-cache/brainsmall.den is missing (scripts/fetch-data.sh)" >&2
            echo '{"case": "head-mirrors", "skipped": "data-cache/brainsmall.den is missing (scripts/fetch-data.sh)"}'
            continue
        fi
        run_case "$scene" "$fb" trace "$here/../assets/scenes/$scene.toml" --gpu \
            --size "$trace_size" --frames "$trace_frames" --output "$tmp/$scene" --json
    done
} | tee "$out/gpu.jsonl"
