#!/usr/bin/env bash
# The image exchanges between MPI ranks (direct send, binary swap, radix-k):
# time and bytes per rank against rank count (2..8, oversubscribed on this
# machine's cores) and image size (256², 512², 1024², RGBA f32, one
# whole-frame image per rank). Needs the `mpi` build:
#   cargo build --release -p flexblock --features mpi
# Writes out/bench/exchange.jsonl (one JSON object per case) and prints a
# table. Usage: benches/exchange.sh [MAX_RANKS] [REPEATS]
set -euo pipefail
cd "$(dirname "$0")/.."
max="${1:-8}"
repeats="${2:-9}"
bin=target/release/flexblock
mkdir -p out/bench
out=out/bench/exchange.jsonl
: > "$out"
for n in $(seq 2 "$max"); do
  timeout 600 mpirun --allow-run-as-root --oversubscribe --bind-to none \
    -x LP_NUM_THREADS=1 -x RAYON_NUM_THREADS=1 -n "$n" \
    "$bin" exchange --sizes 256,512,1024 --repeats "$repeats" --check --json >> "$out"
done
python3 - "$out" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
print(f"{'ranks':>5} {'size':>6} {'exchange':>8} {'ms':>8} {'blend ms':>9} {'KiB max/rank':>13} {'RMSE':>8}")
for r in rows:
    print(f"{r['ranks']:>5} {r['size']:>5}² {r['exchange']:>8} {r['exchange_ms']:>8.2f} {r['blend_ms']:>9.2f} "
          f"{r['max_bytes_per_rank']/1024:>13.0f} {r['rmse_vs_chain']:>8.1e}")
PY
