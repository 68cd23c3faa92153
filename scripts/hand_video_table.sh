#!/usr/bin/env bash
# The hand user path on the second generator (tasks::hand::video): for each data seed, 24 training
# and 3 test takes of 300 camera frames (examples/hand_video.rs), `eval hand --raw` per model seed;
# one JSON line per run. Needs `cargo build --release --examples`.
set -eu
cd "$(dirname "$0")/.."
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
B=${B:-target/release/expectd}
for d in ${DATA_SEEDS:-1 2 3}; do
  rm -rf "$WORK/hv$d"; target/release/examples/hand_video "$d" "$WORK/hv$d" >/dev/null
  for m in ${MODEL_SEEDS:-1 2}; do
    echo "data $d model $m $($B eval hand --train "$WORK/hv$d/train" --test "$WORK/hv$d/test" --raw --seed $m --json 2>/dev/null | tr -d '\n')"
  done
done
