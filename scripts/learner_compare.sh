#!/usr/bin/env bash
# The learner's updates per second under two values of one of its settings, in one real run:
# hrl-replay and two hrl-actor processes (walker_speed, 2 envs each, shared memory) keep
# running while hrl-learner is started again and again, alternating the two values (each
# run a fresh run dir, HRL_COMPARE_UPDATES updates, default 30), for HRL_COMPARE_ROUNDS
# rounds (default 2), after one warm-up run that is not counted (replay filling up, actors
# starting). Each learner's rate is read from its metrics.jsonl: the mean updates_per_second
# and time_batch_wait_ms of every record after the first. Everything shares the machine, as
# in `make demo`.
#
#   bash scripts/learner_compare.sh SETTING VALUE_A VALUE_B [OUT]
#   e.g. bash scripts/learner_compare.sh prefetch false true
#        bash scripts/learner_compare.sh torch_threads 1 2
# (OUT default target/learner-compare/SETTING; the table is OUT/table.md)
set -euo pipefail
cd "$(dirname "$0")/.."
SETTING=${1:?usage: learner_compare.sh SETTING VALUE_A VALUE_B [OUT]}
A=${2:?value A}
B=${3:?value B}
OUT=$(realpath -m "${4:-target/learner-compare/$SETTING}")
UPDATES=${HRL_COMPARE_UPDATES:-30}
ROUNDS=${HRL_COMPARE_ROUNDS:-2}
rm -rf "$OUT"
mkdir -p "$OUT"
cargo build -q --bins -p hrl-replay -p hrl-learner -p hrl-actor -p hrl-orchestrator
BIN=target/debug
PREFIX="hrl-compare-$$"
# The [agent] and [replay] sections actors and learners share.
AGENT_REPLAY="[agent]
preset = \"tiny\"
overrides = [\"agent=dreamerv3\", \"action_size=6\", \"proprio_size=0\"]
[replay]
transport = \"shm\"
shm_prefix = \"$PREFIX/replay\"
table = \"train\""

cat > "$OUT/replay.toml" <<TOML
[server]
grpc_listen = "127.0.0.1:0"
shm_prefix = "$PREFIX/replay"
[log]
dir = "$OUT/replay-log"
fsync = "lossy_os_writeback"
[tables.train]
max_steps = 1000000
samples_per_insert = 32.0
TOML
for id in 1 2; do
  cat > "$OUT/actor-$id.toml" <<TOML
actor_id = $id
run_dir = "$OUT/actor-$id"
[envs]
task = "walker_speed"
count = 2
seed = $id
action_repeat = 2
$AGENT_REPLAY
[params]
transport = "shm"
shm_service = "$PREFIX/params"
TOML
done

# The job's data-plane credentials (replay and the learner authenticate by default).
eval "$($BIN/hrl credentials)"

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT
$BIN/hrl-replay --config "$OUT/replay.toml" > "$OUT/replay.log" 2>&1 &
pids+=($!)
sleep 2
for id in 1 2; do
  $BIN/hrl-actor --config "$OUT/actor-$id.toml" > "$OUT/actor-$id.log" 2>&1 &
  pids+=($!)
done

rate() { # run_dir -> "updates_per_second time_batch_wait_ms" (means over records 2..)
  python3 - "$1/metrics.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
rows = [r for r in rows if "updates_per_second" in r][1:]
ups = [r["updates_per_second"] for r in rows]
wait = [r["time_batch_wait_ms"] for r in rows]
print(f"{sum(ups) / len(ups):.4f} {sum(wait) / len(wait):.1f}")
PY
}

learner() { # name value -> runs one learner to max_updates, prints "updates/s wait_ms"
  local dir="$OUT/learner-$1"
  cat > "$dir.toml" <<TOML
run_dir = "$dir"
max_updates = $UPDATES
log_every = 5
$SETTING = $2
$AGENT_REPLAY
batch_size = 16
seq_len = 64
[params]
publish_every = 10
grpc_listen = "127.0.0.1:0"
shm_service = "$PREFIX/params"
TOML
  $BIN/hrl-learner --config "$dir.toml" > "$dir.log" 2>&1
  rate "$dir"
}

echo "[learner-compare] warm-up run ($SETTING = $A, not counted)"
learner warmup "$A" > /dev/null
{
  echo "| round | $SETTING | updates/s | batch wait ms per update |"
  echo "|---|---|---|---|"
} > "$OUT/table.md"
for round in $(seq 1 "$ROUNDS"); do
  order="$A $B"
  [ $((round % 2)) -eq 0 ] && order="$B $A"
  for value in $order; do
    echo "[learner-compare] round $round: $SETTING = $value, $UPDATES updates"
    read -r ups wait < <(learner "$round-$value" "$value")
    echo "[learner-compare]   $ups updates/s, waited $wait ms per update for its batch"
    echo "| $round | $value | $ups | $wait |" >> "$OUT/table.md"
  done
done
cat "$OUT/table.md"
