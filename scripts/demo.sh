#!/usr/bin/env bash
# `make demo`: the demo-scale proxy experiment `experiments/demo.toml` through a local
# orchestrator, as a user would run it: Director and DreamerV3 (tiny) train to drive the
# point disc to a goal in a short corridor from pixels; they and their untrained selves are
# evaluated greedily; the success table and the trajectories from above are printed and
# drawn. About 20 minutes on 2 cores with the binaries built (1164 s in session 20).
#
# Knobs (environment): HRL_DEMO_OUT (default demo-out), HRL_DEMO_SCALE (real, or smoke: the
# file's [smoke] budgets, a minute or two).
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="${HRL_DEMO_OUT:-demo-out}"
SCALE="${HRL_DEMO_SCALE:-real}"
BIN="$(pwd)/target/debug"
started=$(date +%s)
say() { echo "[demo $(( $(date +%s) - started ))s] $*" >&2; }

rm -rf "$OUT"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
source scripts/local_orchestrator.sh
# The proxy experiments' run shape: batch 16 x 16, replay ratio 64, 4 envs, one torch thread
# per process, so that the two agents train side by side on 2 cores.
start_orchestrator "$OUT" configs/proxy/orchestrator.toml

say "running experiments/demo.toml at scale $SCALE: train both agents in the corridor, evaluate them and their untrained selves"
"$BIN/hrl" experiment run experiments/demo.toml --scale "$SCALE" --results "$OUT/results" --max-running 2
REPORT="$OUT/results/demo$([ "$SCALE" = smoke ] && echo -smoke || true)"
cat "$REPORT/zero-shot.md" | tee "$OUT/results.md"
"$BIN/hrl" status | tee "$OUT/jobs.txt"
say "done in $(( $(date +%s) - started )) s. Outputs: $REPORT/ (zero-shot.md: the success table; trajectories-point_smaze@corridor.png: every evaluation episode from above; learning-curves-train-trained.png), jobs under $OUT/data/jobs/"
