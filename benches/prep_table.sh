#!/usr/bin/env bash
# The prep table of issue #14 (a benchmark, not a test): flexblock prep
# against the in-core scipy.ndimage.label peer on the same raw volumes, and
# prep's peak RSS on a deep and a noisy volume against their budgets.
#
#   cargo bench -p flexblock-benches --bench prep     # the demo raws + prep.json
#   python3 benches/peers/make_volumes.py DIR          # deep.raw, noisy.raw
#   benches/prep_table.sh DIR [FLEXBLOCK]              # -> out/bench/prep_table.jsonl
#
# Needs PyPI numpy and scipy (installed by hand: peers, not dependencies)
# and GNU time. Each run is its own process, so peak RSS is its own.
set -euo pipefail
dir=${1:?usage: benches/prep_table.sh DIR [FLEXBLOCK]}
fb=${2:-target/release/flexblock}
here=$(cd "$(dirname "$0")" && pwd)
raws=$here/../target/bench-prep
out=$here/../out/bench/prep_table.jsonl
mkdir -p "$(dirname "$out")" "$dir/stores"
: > "$out"

# run NAME BUDGET ARGS...: one prep, its wall seconds and peak RSS.
run() {
    local name=$1 budget=$2
    shift 2
    rm -rf "$dir/stores/$name"
    /usr/bin/time -f '%e %M' -o "$dir/time.txt" \
        "$fb" prep "$@" --out "$dir/stores/$name" --memory "$budget" --json >/dev/null 2>&1
    read -r secs kib < "$dir/time.txt"
    echo "{\"case\":\"$name\",\"tool\":\"flexblock\",\"budget\":\"$budget\",\"seconds\":$secs,\"peak_rss_mib\":$((kib / 1024))}" | tee -a "$out"
}

for n in 256 512 1024; do
    raw=$raws/demo-$n.raw
    [ -f "$raw" ] || { echo "missing $raw: run the prep bench first" >&2; exit 1; }
    printf '{"dims":[%d,%d,%d],"voxel":"u8"}\n' "$n" "$n" "$n" > "$raw.json"
    # The bench's seed: the big blob's centre at (0.28, 0.30, 0.30).
    sx=$(python3 -c "print(int(0.28*$n))"); sy=$(python3 -c "print(int(0.30*$n))")
    cat "$raw" > /dev/null
    run "demo-$n" 256M "$raw" --threshold 1:255 --seed "$sx,$sy,$sy"
    python3 "$here/peers/scipy_label.py" "$raw" "$n" "$n" "$n" 1 255 "$sx" "$sy" "$sy" \
        | sed 's/^{/{"case":"demo-'"$n"'","tool":"scipy",/' | tee -a "$out"
done
run deep 64M "$dir/deep.raw" --threshold 100:255 --seed 204,128,0
run noisy-grow 64M "$dir/noisy.raw" --threshold 100:255 --seed 192,192,192
run noisy-mask 64M "$dir/noisy.raw" --nonzero
