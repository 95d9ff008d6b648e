#!/usr/bin/env bash
# The cell-tree across MPI ranks (docs/algorithms.md §15): fetches per rank
# over an orbit under max-work (frame 0) and under the schedules rank 0
# plans from the merged tree (later frames), beside max-work's replay on
# each frame's tree (computed: the replay is exact, tested in
# raytrace/tests/celltree_ranks.rs) and the one-process cell-tree figure.
# Needs the `mpi` build:
#   cargo build --release -p flexblock --features mpi
# Writes out/bench/trace_ranks.jsonl and prints a table.
# Usage: benches/trace_ranks.sh [FRAMES] [CELLS]
set -euo pipefail
cd "$(dirname "$0")/.."
frames="${1:-6}"
cells="${2:-3}"
bin=target/release/flexblock
mkdir -p out/bench
out=out/bench/trace_ranks.jsonl
: > "$out"
for scene in head-mirrors tunnel lake; do
  for k in 1 2; do
    "$bin" trace "assets/scenes/$scene.toml" --size 128x128 --cells "$cells" --capacity "$k" \
      --frames "$frames" --json --output out/bench/trace_ranks/one \
      | python3 -c "import json,sys; [print(json.dumps({**json.loads(l), 'ranks': 1, 'capacity': $k, 'scene_name': '$scene'})) for l in sys.stdin]" >> "$out"
    for n in 2 4; do
      timeout 900 mpirun --allow-run-as-root --oversubscribe --bind-to none \
        -x LP_NUM_THREADS=1 -x RAYON_NUM_THREADS=1 -n "$n" \
        "$bin" trace "assets/scenes/$scene.toml" --size 128x128 --cells "$cells" --capacity "$k" \
        --frames "$frames" --json --output "out/bench/trace_ranks/r$n" \
        | python3 -c "import json,sys; [print(json.dumps({**json.loads(l), 'capacity': $k, 'scene_name': '$scene'})) for l in sys.stdin]" >> "$out"
    done
  done
done
python3 - "$out" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
print(f"{'scene':>13} {'K':>2} {'ranks':>5} {'max-work':>9} {'planned':>8} {'ratio':>6} {'busiest mw/pl':>14} {'plans (frames 1..)':>22}")
groups = {}
for r in rows:
    groups.setdefault((r['scene_name'], r['capacity'], r['ranks']), []).append(r)
for (scene, k, n), rs in groups.items():
    later = rs[1:]
    if n == 1:
        mw = sum(r['fetches_max_work'] for r in later)
        pl = sum(r['fetches_cell_tree'] for r in later)
        busy = ''
        kinds = 'one process'
    else:
        mw = sum(sum(r['fetches_max_work_simulated_per_rank']) for r in later)
        pl = sum(sum(r['fetches_per_rank']) for r in later)
        bm = sum(max(r['fetches_max_work_simulated_per_rank']) for r in later)
        bp = sum(max(r['fetches_per_rank']) for r in later)
        busy = f"{bm}/{bp}"
        assert all(r['fetches_per_rank'] == r['fetches_simulated_per_rank'] for r in rs), 'replay'
        kinds = ','.join(r['scheduler'].removeprefix('cell-tree (').rstrip(')') for r in later)
    print(f"{scene:>13} {k:>2} {n:>5} {mw:>9} {pl:>8} {pl/max(mw,1):>6.3f} {busy:>14} {kinds:>22}")
PY
