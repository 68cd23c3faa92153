#!/usr/bin/env bash
# UCR Wafer development splits: missed faults and false alarms per method, summed over three
# splits of the first 700 rows of Wafer_TRAIN.tsv (the last 300 stay held out) and the given
# model seeds. Recipes are chosen here, never on the held-out rows.
#   scripts/ucr_dev.sh WAFER_TRAIN.tsv "SEEDS" [extra eval flags...]
#   e.g. scripts/ucr_dev.sh ../shared/data/ucr-wafer/Wafer_TRAIN.tsv "$(seq -s' ' 1 25)" --jittered-copies 0
# Split A is the first 700 rows (test: rows 491-700); B moves rows 1-210 to the end, C rows
# 211-420, so that each split's last 210 rows are its test rows. Needs python3 for the sums.
set -euo pipefail
file=$1; seeds=$2; shift 2
bin=${EXPECTD:-target/release/expectd}
dir=$(mktemp -d); trap 'rm -rf "$dir"' EXIT
head -700 "$file" > "$dir/A.tsv"
{ sed -n 211,700p "$file"; sed -n 1,210p "$file"; } > "$dir/B.tsv"
{ sed -n 1,210p "$file"; sed -n 421,700p "$file"; sed -n 211,420p "$file"; } > "$dir/C.tsv"
for s in $seeds; do for split in A B C; do
  "$bin" eval wafer --train "$dir/$split.tsv" --seed "$s" --json "$@"
done; done | python3 -c '
import json, sys
totals = {}
for line in sys.stdin:
    if not line.strip():
        continue
    for method, v in json.loads(line)["methods"].items():
        t = totals.setdefault(method, [0, 0])
        t[0] += round((1 - v["detection"]) * v["faulty_rows"])
        t[1] += round(v["false_detection"] * v["normal_rows"])
for method, (missed, false) in sorted(totals.items()):
    print(f"{method:18s} missed {missed:4d}  false {false:4d}  errors {missed + false:4d}")
'
