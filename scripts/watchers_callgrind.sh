#!/usr/bin/env bash
# The server's instructions per frame (valgrind's callgrind: counts, not seconds, so the same
# on a busy machine) for ?fields= lane frames on 10 streams, with no watcher and with 10 SSE
# watchers on those streams. The counters are zeroed after a warm-up and dumped after a 20 s
# load. Needs valgrind and a release build; prints one line per case.
set -u
cd "$(dirname "$0")/.."
B=${EXPECTD_BIN:-target/release/expectd}
B=$(realpath "$B")
SECONDS_EACH=${SECONDS_EACH:-20}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
measure() { # CASE PORT
  local case=$1 port=$2 curls=()
  valgrind --tool=callgrind --callgrind-out-file="$work/$case.out" "$B" serve --addr 127.0.0.1:$port >/dev/null 2>&1 &
  local server=$!
  for _ in $(seq 300); do curl -fs 127.0.0.1:$port/readyz >/dev/null && break; sleep 0.2; done
  "$B" loadgen --addr 127.0.0.1:$port --transport http --streams 10 --connections 10 \
    --query fields=output,fault_score --duration 3 >/dev/null 2>&1
  if [ "$case" = watched ]; then
    for i in 0 1 2 3 4 5 6 7 8 9; do curl -sN 127.0.0.1:$port/v1/streams/s$i/events > "$work/watch.$i" & curls+=($!); done
    sleep 1
  fi
  callgrind_control -z $server >/dev/null
  "$B" loadgen --addr 127.0.0.1:$port --transport http --streams 10 --connections 32 \
    --query fields=output,fault_score --duration "$SECONDS_EACH" --json > "$work/$case.json" 2>/dev/null
  callgrind_control -d $server >/dev/null
  [ ${#curls[@]} -gt 0 ] && { kill "${curls[@]}"; wait "${curls[@]}" 2>/dev/null; }
  kill -INT $server; wait $server 2>/dev/null
  python3 - "$work" "$case" <<'PY'
import json, sys
work, case = sys.argv[1:]
frames = json.load(open(f"{work}/{case}.json"))["frames"]
total = next(int(l.split()[1]) for l in open(f"{work}/{case}.out.1") if l.startswith(("totals:", "summary:")))
print(f"{case}: {frames} frames, {total / frames:.0f} instructions a frame")
PY
  [ "$case" = watched ] && echo "  events received: $(cat "$work"/watch.* | grep -c '^event: step')"
}
measure none 18291
measure watched 18292
