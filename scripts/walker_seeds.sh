#!/usr/bin/env bash
# A short real run with seeds: a local orchestrator trains one agent (tiny preset) on
# walker_speed once per seed, one job after another, then `hrl plot` draws the actors' real
# episode return against env steps, the seeds as a mean with a min-max band
# (learning-curves.png), and the per-seed table of the last records is written beside it.
# Everything goes through the hrl CLI (gRPC), as a user would.
#
# Knobs (environment): HRL_WALKER_OUT (default walker-out), HRL_WALKER_AGENT (dreamerv3),
# HRL_WALKER_SEEDS ("0 1 2"), HRL_WALKER_STEPS (learner updates per seed, 200).
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="${HRL_WALKER_OUT:-walker-out}"
AGENT="${HRL_WALKER_AGENT:-dreamerv3}"
SEEDS="${HRL_WALKER_SEEDS:-0 1 2}"
STEPS="${HRL_WALKER_STEPS:-200}"
BIN="$(pwd)/target/debug"
started=$(date +%s)
say() { echo "[walker $(( $(date +%s) - started ))s] $*" >&2; }

rm -rf "$OUT"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
source scripts/local_orchestrator.sh
start_orchestrator "$OUT"
hrl() { "$BIN/hrl" "$@"; }

JOBS=()
for seed in $SEEDS; do
  say "training $AGENT seed $seed ($STEPS updates) on walker_speed"
  job=$(hrl train --agent "$AGENT" --task walker_speed --preset tiny --steps "$STEPS" --actors 1 --seed "$seed")
  hrl status "$job"
  JOBS+=("$job")
done

hrl plot "${JOBS[@]}" --out "$OUT/plots"
{
  echo "| job | seed | learner step | env steps | episodes | last episode_return |"
  echo "|---|---|---|---|---|---|"
  i=0
  for seed in $SEEDS; do
    job=${JOBS[$i]}
    # The last metrics record with an episode return.
    tac "$OUT/data/jobs/$job/learner/metrics.jsonl" | grep -m1 '"episode_return"' |
      "$(pwd)/.venv/bin/python" -c "import json,sys; r=json.loads(sys.stdin.read()); print(f\"| $job | $seed | {r['step']} | {r['env_steps']:.0f} | {r['episodes']:.0f} | {r['episode_return']:.1f} |\")"
    i=$((i + 1))
  done
} | tee "$OUT/summary.md"
hrl status | tee "$OUT/jobs.txt"
say "done in $(( $(date +%s) - started )) s: $OUT/plots/learning-curves.png, $OUT/summary.md"
