#!/usr/bin/env bash
# The parser fuzz harness (tests/tests/fuzz.rs) with many cases: every
# parser on mutated copies of valid files, no panic, bounded memory, every
# error naming its file. Usage: scripts/fuzz.sh [CASES_PER_FORMAT] (5000).
# Virtual memory is capped at 8 GB so that an allocation a lying field
# asks for fails loudly; FLEXBLOCK_FUZZ_LOG=1 prints each case first, so
# the last line before such a failure names it.
set -euo pipefail
cd "$(dirname "$0")/.."
cases="${1:-5000}"
ulimit -v 8000000
FLEXBLOCK_FUZZ_CASES="$cases" cargo test --release -p flexblock-tests --test fuzz -- --nocapture
