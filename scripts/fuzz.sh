#!/usr/bin/env bash
# cargo fuzz on replay's decoders of untrusted bytes (issue 15 item 7): each target in fuzz/
# runs for $1 seconds (default 300) on one core, starting from the corpus kept in
# ~/.cache/hrl/fuzz-corpus/<target> (seeded with valid encodings by the first run). Prints a
# line per target: runs, seconds, corpus size, crashes (a crash leaves its input under
# fuzz/artifacts/<target>/ and fails the script).
set -euo pipefail
SECONDS_PER_TARGET="${1:-300}"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
CACHE="$HOME/.cache/hrl"
cd "$ROOT"
command -v cargo-fuzz >/dev/null 2>&1 || cargo +nightly install --locked cargo-fuzz
export CARGO_TARGET_DIR="$CACHE/fuzz-target"
# The decoders' crate links libtorch (hrl-agent's Batch); the binaries find it at run time here.
LIBTORCH="$(sed -n 's/^LIBTORCH = "\(.*\)"$/\1/p' .cargo/config.toml)"
export LD_LIBRARY_PATH="$LIBTORCH/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
cargo +nightly fuzz build --fuzz-dir fuzz
if [ -z "$(ls -A "$CACHE/fuzz-corpus/chunk_decode" 2>/dev/null)" ]; then
  # Built by `cargo fuzz build` beside the targets (same flags, so nothing is compiled twice).
  "$CARGO_TARGET_DIR/x86_64-unknown-linux-gnu/release/seed_corpus" \
    "$CACHE/fuzz-corpus/chunk_decode" "$CACHE/fuzz-corpus/batch_decode"
fi
status=0
for target in chunk_decode batch_decode; do
  corpus="$CACHE/fuzz-corpus/$target"
  mkdir -p "$corpus" "fuzz/artifacts/$target"
  log="$CACHE/fuzz-$target.log"
  echo "[fuzz] $target for ${SECONDS_PER_TARGET}s (log $log)"
  if cargo +nightly fuzz run --fuzz-dir fuzz "$target" "$corpus" -- \
      -max_total_time="$SECONDS_PER_TARGET" -rss_limit_mb=4096 -max_len=1048576 \
      -print_final_stats=1 >"$log" 2>&1; then
    result="no crash"
  else
    result="CRASH (see $log and fuzz/artifacts/$target/)"
    status=1
  fi
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
  echo "[fuzz] $target: $runs runs in ${SECONDS_PER_TARGET}s, corpus $(ls "$corpus" | wc -l) inputs, $result"
done
exit $status
