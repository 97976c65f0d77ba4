#!/usr/bin/env bash
# Director's update time against DreamerV3's at one preset, for one or more train_step
# bench binaries, interleaved round after round (issue 13's "Director at most 1.15x").
# Usage: scripts/director_ratio.sh [ROUNDS] [PRESET] [UPDATES] BINARY...
#   BINARY: a train_step executable, e.g. ~/.cache/hrl/bench-bins/train_step-<sha> as
#   `make bench-vs` leaves them (train_step-head is this checkout's).
# Prints each run's `| PRESET |` row under a `## round R BINARY AGENT` header.
set -euo pipefail
rounds=${1:?rounds}; preset=${2:?preset}; updates=${3:?updates}; shift 3
[ $# -ge 1 ] || { echo "give at least one train_step binary" >&2; exit 2; }
torch_lib=$(ls -d "$HOME"/.cache/hrl/venv-*/lib/python3*/site-packages/torch/lib | head -1)
export LD_LIBRARY_PATH=$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
for r in $(seq 1 "$rounds"); do
  for bin in "$@"; do
    for agent in dreamerv3 director; do
      echo "## round $r $(basename "$bin") $agent"
      "$bin" "$preset" --agent "$agent" --updates "$updates" --batch 16x64 2>&1 \
        | grep -E "peak|^\| $preset "
    done
  done
done
