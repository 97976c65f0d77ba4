#!/bin/bash
# The CUDA run of issue 13, prepared so that a session lent a GPU spends its device minutes
# on measuring, not on setting up. Two steps:
#
#   here (no GPU needed):  make device-bench-prep        # builds the train_step bench in
#                                                          # release and copies it to .device/
#   on the device machine: bash scripts/device_bench.sh  # with .device carried
#
# (the device tool: run(command="bash scripts/device_bench.sh", carry=[".device"],
# timeout_s=540)). The binary links libtorch dynamically; on the device it is pointed at that
# machine's own torch 2.11 (+cu130, like the project venv's wheel) and its nvidia libraries.
#
# What it measures, each a separate train_step process (one warm-up update, then --updates
# timed ones; phase times are device times: the bench sets sync_timings):
#   1. tiny, small and medium, both agents, fp32, host noise: ms per update.
#   2. small, both agents, with noise_on_device=true; then with precision="bf16" too.
#   3. the same preset on the CPU of the device machine is NOT run (16 cores there, 2 here:
#      not this project's CPU figure).
# While they run, nvidia-smi samples GPU utilisation every 200 ms, so each run's share of
# time the GPU is busy can be read beside its ms per update (util.csv, with run markers).
#
# Output under $OUT (or ./device-out when OUT is unset, for a dry run on a CPU machine with
# HRL_BENCH_DEVICE=cpu DEVICE_BENCH_PRESETS=tiny DEVICE_BENCH_UPDATES=1):
#   bench.md   every run's full train_step report, in order, with its command line
#   util.csv   timestamp, GPU utilisation %, memory used; and "# run N: ..." marker lines
#   env.txt    nvidia-smi, the torch the binary ran against
set -u
OUT=${OUT:-$PWD/device-out}
mkdir -p "$OUT"
BIN=${DEVICE_BENCH_BIN:-.device/train_step}
DEVICE=${HRL_BENCH_DEVICE:-cuda:0}
PRESETS=${DEVICE_BENCH_PRESETS:-tiny small medium}
UPDATES=${DEVICE_BENCH_UPDATES:-5}
if [ ! -x "$BIN" ]; then
  echo "device_bench: no $BIN; run 'make device-bench-prep' here and carry .device" >&2
  exit 2
fi

# The device machine's torch and its CUDA libraries (the project venv's on a dry run here).
PY=${DEVICE_BENCH_PYTHON:-python3}
TORCH_DIR=$("$PY" -c 'import os, torch; print(os.path.dirname(torch.__file__))') || {
  echo "device_bench: $PY has no torch" >&2
  exit 2
}
LIBS="$TORCH_DIR/lib"
for d in "$TORCH_DIR"/../nvidia/*/lib "$TORCH_DIR"/../nvidia/*/*/lib; do
  [ -d "$d" ] && LIBS="$LIBS:$d"
done
export LD_LIBRARY_PATH="$LIBS${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export HRL_BENCH_DEVICE="$DEVICE"
{
  date -u
  nvidia-smi 2>&1 || echo "(no nvidia-smi)"
  "$PY" -c 'import torch; print("torch", torch.__version__, "cuda", torch.version.cuda, "available", torch.cuda.is_available())'
  echo "LD_LIBRARY_PATH=$LD_LIBRARY_PATH"
  echo "missing libraries:"; ldd "$BIN" | grep "not found" || echo "(none)"
} > "$OUT/env.txt" 2>&1

UTIL="$OUT/util.csv"
: > "$UTIL"
SAMPLER=
if command -v nvidia-smi > /dev/null && [[ "$DEVICE" == cuda* ]]; then
  nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,noheader \
    -lms 200 >> "$UTIL" 2>&1 &
  SAMPLER=$!
fi

n=0
bench() { # SETTINGS PRESET AGENT
  n=$((n + 1))
  local settings=$1 preset=$2 agent=$3
  echo "# run $n: $preset $agent ${settings:-fp32 host noise} $(date -u +%H:%M:%S.%N)" >> "$UTIL"
  {
    echo "## run $n: $preset, $agent, ${settings:-default settings}"
    echo
    echo "\`HRL_BENCH_DEVICE=$DEVICE HRL_BENCH_SET='$settings' $BIN $preset --agent $agent --updates $UPDATES\`"
    echo
    echo '```'
    HRL_BENCH_SET="$settings" timeout 300 "$BIN" "$preset" --agent "$agent" --updates "$UPDATES" 2>&1
    echo "exit $?"
    echo '```'
    echo
  } >> "$OUT/bench.md"
  echo "# run $n ends $(date -u +%H:%M:%S.%N)" >> "$UTIL"
}

: > "$OUT/bench.md"
for preset in $PRESETS; do
  for agent in dreamerv3 director; do
    bench "" "$preset" "$agent"
  done
done
SETTINGS_PRESET=${DEVICE_BENCH_SETTINGS_PRESET:-small}
for agent in dreamerv3 director; do
  bench "noise_on_device=true" "$SETTINGS_PRESET" "$agent"
  bench 'noise_on_device=true precision="bf16"' "$SETTINGS_PRESET" "$agent"
done
[ -n "$SAMPLER" ] && kill "$SAMPLER"
grep -h "update ms\|^| \(tiny\|small\|medium\)\|^## run\|exit " "$OUT/bench.md"
