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
