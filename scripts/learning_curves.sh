#!/usr/bin/env bash
# The learning benchmark of the random-target point reach (`make learning-curves`): 3 seeds x
# 2 agents, each trained by `point_reach_curve` (agent/examples) until it reaches the bar or
# its update budget, its curve appended to docs/learning/point_reach.csv; then the plot
# (point_reach.png) and the table of updates-to-solve (point_reach.md).
#
# Resumable: an (agent, seed) already in the CSV is skipped, so a rerun continues where a
# stopped one left off. A run's rows are written only when it ends, so stopping (Ctrl-C)
# leaves every finished seed's rows intact and no partial curve; the script then says which
# seeds are missing.
#
# HRL_CURVE_AGENTS (default "dreamerv3 director"), HRL_CURVE_SEEDS (default "1 2 3").
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=docs/learning
CSV=$OUT/point_reach.csv
mkdir -p "$OUT"
AGENTS=${HRL_CURVE_AGENTS:-dreamerv3 director}
SEEDS=${HRL_CURVE_SEEDS:-1 2 3}
BIN=target/debug/examples/point_reach_curve
cargo build -q -p hrl-agent --example point_reach_curve || exit 1

# The update budget of each agent: the learning tests' (flat 1400; Director 2000, the
# budget of its random-target test).
budget() { [ "$1" = director ] && echo 2000 || echo 1400; }

# How each agent is configured and evaluated: the learning tests' settings. Director's are
# those of its random-target test (tests/director_point_reach.rs): the reference's advantage
# normaliser, the manager's learning rate 1e-3, the world model's 2e-3, evaluated with a
# sampled skill and the worker's mode (the reference's evaluation policy;
# docs/learning/director/).
settings() {
  if [ "$1" = director ]; then
    echo "--eval-mode sampled_goal_greedy_action director.normalise_advantage=true director.manager_opt.lr=1e-3 model_opt.lr=2e-3"
  fi
}

done_run() { [ -f "$CSV" ] && grep -q "^$1,$2," "$CSV"; }

missing() {
  local out=()
  for agent in $AGENTS; do for seed in $SEEDS; do
    done_run "$agent" "$seed" || out+=("$agent seed $seed")
  done; done
  printf '%s\n' "${out[@]}"
}

child=""
stopped() {
  [ -n "$child" ] && kill "$child" 2>/dev/null
  echo
  echo "[learning-curves] stopped; finished seeds are in $CSV. Missing:"
  missing | sed 's/^/  /'
  echo "[learning-curves] rerun 'make learning-curves' to continue."
  exit 130
}
trap stopped INT TERM

for agent in $AGENTS; do
  for seed in $SEEDS; do
    if done_run "$agent" "$seed"; then
      echo "[learning-curves] $agent seed $seed: in $CSV, skipped"
      continue
    fi
    echo "[learning-curves] $agent seed $seed: training (log: $OUT/$agent-seed$seed.log)"
    # shellcheck disable=SC2046 # settings are words
    "$BIN" --agent "$agent" --seed "$seed" --max-updates "$(budget "$agent")" \
      --csv "$CSV" $(settings "$agent") > "$OUT/$agent-seed$seed.log" 2>&1 &
    child=$!
    wait "$child" || { echo "[learning-curves] $agent seed $seed failed: see $OUT/$agent-seed$seed.log"; }
    tail -n 1 "$OUT/$agent-seed$seed.log"
  done
done

.venv/bin/python scripts/learning_curves.py "$CSV" "$OUT/point_reach.png" "$OUT/point_reach.md"
left=$(missing)
if [ -n "$left" ]; then
  echo "[learning-curves] missing:"; echo "$left" | sed 's/^/  /'
fi
