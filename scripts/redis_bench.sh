#!/usr/bin/env bash
# The in-memory server beside 1, 2 and 3 replicas sharing one Redis, in one run, on this machine:
# lane frames, ?fields=output,fault_score, 32 connections, 1000 streams, each load 10 s (ROUNDS
# rounds of the in-memory server against two replicas, then 1 and 3 replicas once); then
# Redis's memory per idle lane stream and a hands stream's record. Needs a release build
# (cargo build --release) and redis-server. Prints one JSON line per load.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${EXPECTD_BIN:-target/release/expectd}
SECONDS_EACH=${SECONDS_EACH:-10}
STEP_THREADS=${STEP_THREADS:-}
work=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT

port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
wait_ready() { for _ in $(seq 100); do curl -fs "http://$1/readyz" >/dev/null && return; sleep 0.1; done; echo "$1 not ready" >&2; exit 1; }
serve() { # ADDR [ARGS...]
  local addr=$1; shift
  $BIN serve --addr "$addr" ${STEP_THREADS:+--step-threads $STEP_THREADS} "$@" 2>>"$work/serve.log" &
  pids+=($!); wait_ready "$addr"
}
load() { # LABEL ROUTING TARGET...
  local label=$1 routing=$2; shift 2
  local targets=(); for t in "$@"; do targets+=(--target "$t"); done
  local cpu0; cpu0=$(redis_cpu)
  printf '%s ' "$label"
  $BIN loadgen "${targets[@]}" --routing "$routing" --query fields=output,fault_score --connections 32 \
    --streams 1000 --duration "$SECONDS_EACH" --threads 2 --json
  echo "  redis CPU seconds in that load: $(( $(redis_cpu) - cpu0 ))"
}
redis_cpu() { ps -o times= -p "$redis_pid" | tr -d ' '; }

rport=$(port)
# PERSIST=aof (default): the deploy's AOF, appendfsync everysec; PERSIST=none: Redis keeps nothing.
case ${PERSIST:-aof} in
  aof) persist=(--appendonly yes --appendfsync everysec) ;;
  none) persist=(--appendonly no) ;;
  *) echo "PERSIST is aof or none" >&2; exit 2 ;;
esac
redis-server --port "$rport" --bind 127.0.0.1 --dir "$work" --save '' "${persist[@]}" \
  --daemonize no --loglevel warning &
redis_pid=$!; pids+=($redis_pid)
for _ in $(seq 100); do redis-cli -p "$rport" ping 2>/dev/null | grep -q PONG && break; sleep 0.1; done
url=redis://127.0.0.1:$rport

# Every server runs from the start (an idle one costs nothing); the in-memory server and the
# two-replica loads are interleaved for ROUNDS rounds, so each ratio is of the same minutes.
m=127.0.0.1:$(port); serve "$m"
a=127.0.0.1:$(port); b=127.0.0.1:$(port); c=127.0.0.1:$(port)
serve "$a" --state "$url"
serve "$b" --state "$url"
serve "$c" --state "$url"
for round in $(seq "${ROUNDS:-3}"); do
  load memory sticky "$m"
  load "redis-2-sticky" sticky "$a" "$b"
  load "redis-2-round-robin" round-robin "$a" "$b"
done
load "redis-1" sticky "$a"
load "redis-3-sticky" sticky "$a" "$b" "$c"
load "redis-3-round-robin" round-robin "$a" "$b" "$c"

# Memory: 2000 new idle lane streams (two frames each, as the in-memory fill does).
redis-cli -p "$rport" flushall >/dev/null
before=$(redis-cli -p "$rport" info memory | awk -F: '/^used_memory:/{print $2}' | tr -d '\r')
$BIN loadgen --target "$a" --transport fill --streams 2000 --connections 16 --duration 60 --json >/dev/null
after=$(redis-cli -p "$rport" info memory | awk -F: '/^used_memory:/{print $2}' | tr -d '\r')
keys=$(redis-cli -p "$rport" dbsize)
echo "lane: $keys streams, used_memory $(( (after - before) / keys )) bytes per stream," \
  "MEMORY USAGE expectd:{s0} $(redis-cli -p "$rport" memory usage 'expectd:{s0}') bytes," \
  "record $(redis-cli -p "$rport" hstrlen 'expectd:{s0}' rec) bytes"
python3 - "$a" <<'PY'
import json, sys, urllib.request
frame = [0.0] * (48 * 48)
body = json.dumps({"model": "hands", "frame": frame}).encode()
for _ in range(2):
    urllib.request.urlopen(urllib.request.Request(f"http://{sys.argv[1]}/v1/streams/h/frames", body, {"content-type": "application/json"})).read()
PY
echo "hands: MEMORY USAGE expectd:{h} $(redis-cli -p "$rport" memory usage 'expectd:{h}') bytes," \
  "record $(redis-cli -p "$rport" hstrlen 'expectd:{h}' rec) bytes"
