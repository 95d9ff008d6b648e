#!/usr/bin/env bash
# Sets up (Debian packages, crates), prepares the built-in demo volume into
# a store (out/demo.store) and renders it from bricks streamed through the
# GPU brick pool to out/demo.exr and out/demo.png. Extra arguments go to
# `flexblock render` (e.g. --device-memory 1M --frames 8 --json).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. scripts/env.sh
cargo build -q -p flexblock
bin=target/debug/flexblock
"$bin" prep --nonzero --out out/demo.store
"$bin" render --store out/demo.store --output out/demo.exr --shading "$@"
