#!/usr/bin/env bash
# `make demo`: a local orchestrator trains Director and DreamerV3 (tiny preset) briefly on
# walker_speed, evaluates both zero-shot on the speed grid 0..8, prints the side-by-side
# table and writes the plots. Everything goes through the hrl CLI (gRPC), as a user would.
#
# Knobs (environment): HRL_DEMO_OUT (default demo-out), HRL_DEMO_DREAMER_STEPS,
# HRL_DEMO_DIRECTOR_STEPS (learner updates), HRL_DEMO_EPISODES (per target speed).
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="${HRL_DEMO_OUT:-demo-out}"
DREAMER_STEPS="${HRL_DEMO_DREAMER_STEPS:-120}"
DIRECTOR_STEPS="${HRL_DEMO_DIRECTOR_STEPS:-60}"
EPISODES="${HRL_DEMO_EPISODES:-1}"
BIN="$(pwd)/target/debug"
started=$(date +%s)
say() { echo "[demo $(( $(date +%s) - started ))s] $*" >&2; }

rm -rf "$OUT"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
source scripts/local_orchestrator.sh
start_orchestrator "$OUT"

hrl() { "$BIN/hrl" "$@"; }

say "training dreamerv3 ($DREAMER_STEPS updates) and director ($DIRECTOR_STEPS updates) on walker_speed"
DREAMER=$(hrl train --agent dreamerv3 --task walker_speed --preset tiny --steps "$DREAMER_STEPS" --actors 1 --seed 0)
DIRECTOR=$(hrl train --agent director --task walker_speed --preset tiny --steps "$DIRECTOR_STEPS" --actors 1 --seed 0)
hrl status "$DREAMER"
hrl status "$DIRECTOR"

checkpoint() { ls "$OUT/data/jobs/$1/learner/checkpoints/"step-*.ckpt | sort | tail -1; }
say "evaluating both zero-shot on the speed grid 0..8 ($EPISODES episode(s) per speed)"
EVAL_DREAMER=$(hrl eval --checkpoint "$(checkpoint "$DREAMER")" --suite walker_speed --episodes "$EPISODES")
EVAL_DIRECTOR=$(hrl eval --checkpoint "$(checkpoint "$DIRECTOR")" --suite walker_speed --episodes "$EPISODES")
hrl status "$EVAL_DREAMER"
hrl status "$EVAL_DIRECTOR"

say "results (mean over episodes; $EVAL_DREAMER = dreamerv3, $EVAL_DIRECTOR = director)"
hrl results "$EVAL_DREAMER" "$EVAL_DIRECTOR" | tee "$OUT/results.txt"
hrl results "$EVAL_DREAMER" "$EVAL_DIRECTOR" --format csv >"$OUT/results.csv"
hrl plot "$DREAMER" "$DIRECTOR" "$EVAL_DREAMER" "$EVAL_DIRECTOR" --out "$OUT/plots"
hrl status | tee "$OUT/jobs.txt"
say "done in $(( $(date +%s) - started )) s. Outputs: $OUT/results.txt, $OUT/results.csv, $OUT/plots/*.png, jobs under $OUT/data/jobs/"
