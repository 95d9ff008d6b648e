#!/usr/bin/env bash
# Sets up (Debian packages, crates) and renders the built-in demo volume to
# out/demo.exr and out/demo.png. Extra arguments go to `flexblock render`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. scripts/env.sh
cargo run -p flexblock -- render --output out/demo.exr --shading "$@"
