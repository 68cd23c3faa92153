#!/usr/bin/env bash
# The Open Inference Protocol beside the native routes, in one run (BENCHMARKS.md): the native
# octet-stream POST against v2 REST with binary tensors, and the native WebSocket against gRPC
# ModelStreamInfer; three rounds, interleaved, on lane frames: full replies (every output), or
# with FIELDS=output,fault_score trimmed ones (the native ?fields=, the protocol's `outputs`).
set -u
cd "$(dirname "$0")/.."
B=${EXPECTD_BIN:-target/release/expectd}
PORT=18241
GRPC=18242
SECONDS_EACH=${SECONDS_EACH:-6}
$B serve --addr 127.0.0.1:$PORT --grpc-addr 127.0.0.1:$GRPC 2>/dev/null & SPID=$!
sleep 1
TRIM=${FIELDS:+--query fields=$FIELDS}
HTTP="--streams 1000 --connections 32 --duration $SECONDS_EACH --json $TRIM"
STREAMED="--streams 100 --window 16 --duration $SECONDS_EACH --json $TRIM"
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for round in 1 2 3; do
  echo "native-octet $($B loadgen --addr 127.0.0.1:$PORT --transport http --encoding binary $HTTP)"
  echo "v2-binary    $($B loadgen --addr 127.0.0.1:$PORT --transport v2 $HTTP)"
  echo "native-ws    $($B loadgen --addr 127.0.0.1:$PORT --transport ws --encoding binary $STREAMED)"
  echo "grpc-stream  $($B loadgen --addr 127.0.0.1:$GRPC --transport grpc $STREAMED)"
  echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
done
kill $SPID; wait $SPID
