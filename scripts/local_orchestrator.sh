# Sourced by scripts/demo.sh and scripts/walker_seeds.sh: a local hrl-orchestrator for a brief
# CPU run, reached through the hrl CLI as a user would.
#
# start_orchestrator OUT [CONFIG]: writes OUT/orchestrator.toml (data under OUT/data), starts
# the orchestrator with a fresh token, stops it when the calling script exits, and exports
# HRL_TOKEN and HRL_ADDRESS. Needs BIN (the binaries' directory) and `say`.
#
# Without CONFIG, the data-plane shape: training starts after 512 env steps, and the learner
# never holds the actor back (tolerance 1e9), so env steps grow at the actor's pace. With
# CONFIG (an orchestrator config file, e.g. configs/proxy/orchestrator.toml), its settings,
# listening on a free local port with the data under OUT/data.
start_orchestrator() {
  local out=$1 config=${2:-}
  export HRL_TOKEN="local-$(od -An -N8 -tx8 /dev/urandom | tr -d ' ')"
  if [ -n "$config" ]; then
    sed -e 's|^listen = .*|listen = "127.0.0.1:0"|' -e "s|^data_dir = .*|data_dir = \"$out/data\"|" \
      "$config" > "$out/orchestrator.toml"
  else
    cat > "$out/orchestrator.toml" <<TOML
listen = "127.0.0.1:0"
data_dir = "$out/data"

[run]
batch_size = 16
seq_len = 32
chunk_steps = 32
samples_per_insert = 64.0
tolerance = 1000000000.0
min_size = 512
publish_every = 10
log_every = 5
TOML
  fi
  say "starting hrl-orchestrator (logs: $out/orchestrator.log)"
  "$BIN/hrl-orchestrator" --config "$out/orchestrator.toml" >"$out/orchestrator.stdout" 2>"$out/orchestrator.log" &
  ORCH=$!
  trap 'kill -TERM $ORCH 2>/dev/null || true; wait $ORCH 2>/dev/null || true' EXIT
  for _ in $(seq 1 600); do
    grep -q "^hrl-orchestrator listening on " "$out/orchestrator.stdout" 2>/dev/null && break
    kill -0 $ORCH 2>/dev/null || { cat "$out/orchestrator.log" >&2; exit 1; }
    sleep 0.1
  done
  HRL_ADDRESS="http://$(sed -n 's/^hrl-orchestrator listening on //p' "$out/orchestrator.stdout" | head -1)"
  export HRL_ADDRESS
  say "orchestrator at $HRL_ADDRESS"
}
