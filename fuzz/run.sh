#!/usr/bin/env bash
# Builds the fuzz targets with libFuzzer's coverage instrumentation (the flags cargo-fuzz
# passes) on the nightly toolchain, and runs one target for a fixed time:
#   fuzz/run.sh TARGET SECONDS      one target (wire, mcap, urdf_mjcf, calibration, configs, shard,
#                                   manifest, robotiq_status, ros2_cdr, fci_state), from its seed corpus in fuzz/corpus/TARGET
#   fuzz/run.sh all SECONDS         each in turn
# A crash or a hang fails it, with the input in fuzz/artifacts/TARGET/. New inputs libFuzzer
# finds go into target/fuzz-corpus/TARGET (not committed). For hours: fuzz/run.sh mcap 14400.
set -euo pipefail
cd "$(dirname "$0")"
target=${1:?usage: fuzz/run.sh TARGET|all SECONDS}
seconds=${2:?usage: fuzz/run.sh TARGET|all SECONDS}
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR_FUZZ:-$(pwd)/../target/fuzz}"
# --target: the instrumentation goes into the targets, not into build scripts and proc macros.
cargo +nightly build --release --bins --quiet --target x86_64-unknown-linux-gnu
targets=(wire mcap urdf_mjcf calibration configs shard manifest robotiq_status ros2_cdr fci_state)
[ "$target" = all ] || targets=("$target")
for t in "${targets[@]}"; do
  corpus="$CARGO_TARGET_DIR/../fuzz-corpus/$t"
  mkdir -p "$corpus" "artifacts/$t"
  echo "fuzzing $t for $seconds s"
  # -rss_limit_mb: an input that makes a decoder allocate more than 2 GB is a finding.
  "$CARGO_TARGET_DIR/x86_64-unknown-linux-gnu/release/$t" -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 \
    -artifact_prefix="artifacts/$t/" -print_final_stats=1 "$corpus" "corpus/$t" 2>&1 | grep -E "^(stat::|#[0-9]+ +DONE|==|SUMMARY|Done|INFO: (Seed|A corpus))" || true
  if ls "artifacts/$t"/* >/dev/null 2>&1; then
    echo "fuzz target $t found a crash or a hang: fuzz/artifacts/$t/" >&2
    exit 1
  fi
done
