#!/usr/bin/env bash
# Throughput of ?fields= frames (lane, 10 streams, 32 connections) with no watcher and with 10
# SSE watchers on the 10 streams posted to, rounds interleaved. With BASELINE=path/to/expectd
# (another build, e.g. the commit before the page), each round also loads that binary unwatched.
set -u
cd "$(dirname "$0")/.."
B=${EXPECTD_BIN:-target/release/expectd}
ROUNDS=${ROUNDS:-3}
SECONDS_EACH=${SECONDS_EACH:-6}
PORT=18231
BASE_PORT=18232
work=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; wait 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
wait_ready() { for _ in $(seq 100); do curl -fs "http://127.0.0.1:$1/readyz" >/dev/null && return; sleep 0.1; done; echo "port $1 not ready" >&2; exit 1; }
$B serve --addr 127.0.0.1:$PORT 2>/dev/null & pids+=($!)
wait_ready $PORT
if [ -n "${BASELINE:-}" ]; then
  "$BASELINE" serve --addr 127.0.0.1:$BASE_PORT 2>/dev/null & pids+=($!)
  wait_ready $BASE_PORT
fi
load() { $B loadgen --addr 127.0.0.1:$1 --transport http --streams 10 --connections 32 \
  --query fields=output,fault_score --duration "$2" --json; }
load $PORT 2 >/dev/null
[ -n "${BASELINE:-}" ] && load $BASE_PORT 2 >/dev/null
for round in $(seq "$ROUNDS"); do
  [ -n "${BASELINE:-}" ] && echo "baseline $(load $BASE_PORT "$SECONDS_EACH")"
  echo "none $(load $PORT "$SECONDS_EACH")"
  curls=()
  for i in 0 1 2 3 4 5 6 7 8 9; do curl -sN 127.0.0.1:$PORT/v1/streams/s$i/events > "$work/watch.$i" & curls+=($!); done
  sleep 0.5
  echo "watched $(load $PORT "$SECONDS_EACH")"
  kill "${curls[@]}"; wait "${curls[@]}" 2>/dev/null
  echo "events received: $(cat "$work"/watch.* | grep -c '^event: step') lagged: $(cat "$work"/watch.* | grep -c '^event: lagged')"
done
