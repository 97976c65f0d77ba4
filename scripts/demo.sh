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
export HRL_TOKEN="demo-$(od -An -N8 -tx8 /dev/urandom | tr -d ' ')"

# A data-plane shape for a brief CPU run: training starts after 512 env steps, and the
# learner is never held back by the train ratio (a demo has one actor per job).
cat > "$OUT/orchestrator.toml" <<EOF
listen = "127.0.0.1:0"
data_dir = "$OUT/data"

[run]
batch_size = 16
seq_len = 32
chunk_steps = 32
samples_per_insert = 64.0
tolerance = 1000000000.0
min_size = 512
publish_every = 10
log_every = 5
EOF

say "starting hrl-orchestrator (logs: $OUT/orchestrator.log)"
"$BIN/hrl-orchestrator" --config "$OUT/orchestrator.toml" >"$OUT/orchestrator.stdout" 2>"$OUT/orchestrator.log" &
ORCH=$!
trap 'kill -TERM $ORCH 2>/dev/null || true; wait $ORCH 2>/dev/null || true' EXIT
for _ in $(seq 1 600); do
  grep -q "^hrl-orchestrator listening on " "$OUT/orchestrator.stdout" 2>/dev/null && break
  kill -0 $ORCH 2>/dev/null || { cat "$OUT/orchestrator.log" >&2; exit 1; }
  sleep 0.1
done
export HRL_ADDRESS="http://$(sed -n 's/^hrl-orchestrator listening on //p' "$OUT/orchestrator.stdout" | head -1)"
say "orchestrator at $HRL_ADDRESS"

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
