#!/usr/bin/env bash
# Sets up (Debian packages, crates) and runs the whole test suite: unit,
# property and GPU tests (lavapipe, Khronos validation layer on: any
# validation error or warning fails a test), and the MPI tests: the `mpi`
# feature is built, and `app/tests/mpi.rs` runs real ranks under mpirun
# (it fails, never skips, when OpenMPI is missing). Clippy checks the
# engine first. Extra arguments go to cargo test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. scripts/env.sh
export PROPTEST_CASES="${PROPTEST_CASES:-64}"
export FLEXBLOCK_VALIDATION="${FLEXBLOCK_VALIDATION:-1}"
# The engine's lints, too_many_lines (engine/clippy.toml) among them.
cargo clippy -p flexblock-engine --all-targets -- -D warnings
cargo test --workspace --features flexblock/mpi "$@"
# The docs: no citation of notes outside the repository, no citation of a
# doc file or section that does not exist.
bash scripts/check-docs.sh
# The store format as docs/store-format.md specifies it, checked by a
# reader written from the spec alone (Python's standard library) on a
# store prepped here, pyramid levels included.
check=$(mktemp -d)
trap 'rm -rf "$check"' EXIT
target/debug/flexblock prep --demo-size 48 --brick 16 --nonzero --out "$check/demo.store" >/dev/null
python3 scripts/check-store.py "$check/demo.store"
