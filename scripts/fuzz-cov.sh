#!/usr/bin/env bash
# Coverage-guided fuzzing of every file reader with cargo-fuzz (libFuzzer):
# the targets in fuzz/fuzz_targets/ (nrrd nifti vti tiff stack raw dicom
# scene tree grouping profile store) each get SECONDS of libFuzzer, one
# after another, starting from the committed corpus fuzz/corpus/TARGET.
#
#   scripts/fuzz-cov.sh [SECONDS] [TARGET]     default: 600 s, every target
#   scripts/fuzz-cov.sh --seeds                rewrite the seed files (the
#       suite's valid files, tests/tests/fuzz.rs) into fuzz/corpus/
#   FUZZ_UPDATE_CORPUS=1 scripts/fuzz-cov.sh … replace fuzz/corpus/TARGET
#       by the smallest set of the run's inputs covering every edge it saw
#
# Limits, per input: -malloc_limit_mb=64 (the bound the README states for
# any parse), -rss_limit_mb=2048, -timeout=1 (no input over 1 s), and a
# -max_len per target. Any crash, leak, over-limit allocation or timeout
# is a failure: libFuzzer writes the input to fuzz/artifacts/TARGET/ and
# the script exits 1 (turn each into a test: tests/data/ and the expected
# error). A summary line per target (executions, coverage, corpus) goes
# to stdout and is appended to fuzz/work/summary.txt.
#
# Toolchain: libFuzzer's instrumentation needs nightly features. The
# script uses an installed nightly toolchain (`rustup toolchain list`),
# else stable with RUSTC_BOOTSTRAP=1, and says which; cargo-fuzz is
# installed with cargo when missing.
set -euo pipefail
cd "$(dirname "$0")/.."

all=(nrrd nifti vti tiff stack raw dicom scene tree grouping profile store)
declare -A max_len=(
  [nrrd]=4096 [nifti]=4096 [vti]=8192 [tiff]=8192 [stack]=8192 [raw]=2048
  [dicom]=8192 [scene]=8192 [tree]=8192 [grouping]=4096 [profile]=4096
  [store]=131072
)

if [[ "${1:-}" == "--seeds" ]]; then
  . scripts/env.sh 2>/dev/null || true
  FLEXBLOCK_FUZZ_SEEDS="$PWD/fuzz/corpus" cargo test -p flexblock-tests --test fuzz \
    the_fuzz_targets_are_seeded -- --nocapture
  echo "fuzz-cov: seeds written under fuzz/corpus/"
  exit 0
fi

seconds="${1:-600}"
targets=("${all[@]}")
if [[ -n "${2:-}" ]]; then
  if [[ -z "${max_len[$2]:-}" ]]; then
    echo "fuzz-cov: no target \`$2\` (targets: ${all[*]})" >&2
    exit 2
  fi
  targets=("$2")
fi

if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  fuzz=(cargo +nightly fuzz)
  echo "fuzz-cov: toolchain: nightly ($(rustc +nightly --version))"
else
  export RUSTC_BOOTSTRAP=1
  fuzz=(cargo fuzz)
  echo "fuzz-cov: toolchain: stable with RUSTC_BOOTSTRAP=1 ($(rustc --version))"
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz-cov: installing cargo-fuzz"
  cargo install cargo-fuzz --locked
fi

cd fuzz
if [[ ${#targets[@]} -eq 1 ]]; then
  "${fuzz[@]}" build -O "${targets[0]}"
else
  "${fuzz[@]}" build -O
fi
mkdir -p work
echo "# $(date -u +%FT%TZ): ${targets[*]}, ${seconds} s each" >> work/summary.txt
failed=0
for t in "${targets[@]}"; do
  # A working corpus: the committed one plus what this run adds.
  rm -rf "work/$t"
  mkdir -p "work/$t" "artifacts/$t"
  cp -r "corpus/$t/." "work/$t/" 2>/dev/null || true
  log="work/$t.log"
  echo "fuzz-cov: $t for ${seconds} s (max_len ${max_len[$t]})"
  started=$(date +%s)
  set +e
  FLEXBLOCK_FUZZ_SCRATCH="${TMPDIR:-/tmp}" "${fuzz[@]}" run -O "$t" "work/$t" -- \
    -max_total_time="$seconds" -malloc_limit_mb=64 -rss_limit_mb=2048 -timeout=1 \
    -max_len="${max_len[$t]}" -print_final_stats=1 >"$log" 2>&1
  rc=$?
  set -e
  took=$(( $(date +%s) - started ))
  # libFuzzer's last status line: #executions, coverage, features, corpus.
  last=$(grep -E '^#[0-9]+' "$log" | tail -n 1 || true)
  execs=$(sed -nE 's/^#([0-9]+).*/\1/p' <<<"$last")
  cov=$(sed -nE 's/.* cov: ([0-9]+).*/\1/p' <<<"$last")
  ft=$(sed -nE 's/.* ft: ([0-9]+).*/\1/p' <<<"$last")
  corp=$(sed -nE 's/.* corp: ([0-9]+).*/\1/p' <<<"$last")
  status=ok
  if [[ $rc -ne 0 ]]; then
    status="FAILED (exit $rc; input in fuzz/artifacts/$t/, log fuzz/$log)"
    failed=1
    grep -E 'ERROR|panicked|SUMMARY' "$log" | head -n 5 >&2 || true
  fi
  line="$t: ${execs:-0} executions in ${took} s, coverage ${cov:-?} edges, ${ft:-?} features, corpus ${corp:-?}: $status"
  echo "$line" | tee -a work/summary.txt
  if [[ $rc -eq 0 && "${FUZZ_UPDATE_CORPUS:-0}" == 1 ]]; then
    rm -rf "work/$t.min" && mkdir -p "work/$t.min"
    # The smallest set covering every edge (hit counts aside): the
    # committed corpora stay small.
    "${fuzz[@]}" run -O "$t" "work/$t.min" "work/$t" -- -merge=1 \
      -set_cover_merge=1 -use_counters=0 \
      -malloc_limit_mb=64 -rss_limit_mb=2048 -timeout=1 -max_len="${max_len[$t]}" \
      >"work/$t.merge.log" 2>&1
    rm -rf "corpus/$t" && mv "work/$t.min" "corpus/$t"
    echo "fuzz-cov: $t: corpus/$t minimised to $(ls "corpus/$t" | wc -l) inputs"
  fi
done
exit "$failed"
