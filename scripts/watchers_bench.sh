#!/usr/bin/env bash
# Throughput of ?fields= frames with and without 10 SSE watchers on the 10 streams posted to.
set -u
cd "$(dirname "$0")/.."
B=target/release/expectd
PORT=18231
$B serve --addr 127.0.0.1:$PORT 2>/dev/null & SPID=$!
sleep 1
LG="$B loadgen --addr 127.0.0.1:$PORT --transport http --streams 10 --connections 32 --query fields=output,fault_score --json"
$LG --duration 2 >/dev/null
for round in 1 2 3; do
  echo "none $($LG --duration 6)"
  CURLS=""
  for i in 0 1 2 3 4 5 6 7 8 9; do curl -sN 127.0.0.1:$PORT/v1/streams/s$i/events > /tmp/watch.$i & CURLS="$CURLS $!"; done
  sleep 0.5
  echo "watched $($LG --duration 6)"
  kill $CURLS; wait $CURLS 2>/dev/null
  echo "events received: $(cat /tmp/watch.* | grep -c '^event: step') lagged: $(cat /tmp/watch.* | grep -c '^event: lagged')"
done
kill $SPID; wait $SPID
