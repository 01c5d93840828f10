#!/usr/bin/env bash
# `hitchbench report` of a 1 km recording against the run that made it (docs/performance.md):
#   wall and CPU time of `hitchbench run --distance-m 1000` and of `hitchbench report` on its
#   file, medians of REPS, and the report's size.
# Usage: benchmarks/report_timing.sh BIN [REPS] [ENCODING]
#   BIN is a release build of hitchbench (cargo build --release; target/release/hitchbench).
#   ENCODING (json | protobuf): `[record] encoding` of the run; empty: the default (protobuf).
set -euo pipefail
bin=$(cd "$(dirname "$1")" && pwd)/$(basename "$1"); reps=${2:-3}; enc=${3:-}
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
run_cfg=()
if [ -n "$enc" ]; then
  printf '[record]\nencoding = "%s"\n' "$enc" > "$work/run.toml"
  run_cfg=(--config "$work/run.toml")
fi
wall() {
  local TIMEFORMAT='%R %U %S' t
  t=$( { time "$@" > /dev/null 2>&1; } 2>&1 )
  set -- $t
  echo "$1 $(echo "$2 + $3" | bc -l)"
}
median() { awk -v c="$1" '{print $c}' | sort -g | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR+1)/2] : (a[NR/2] + a[NR/2+1]) / 2}'; }
: > "$work/run"; : > "$work/report"
for i in $(seq "$reps"); do
  wall "$bin" run "${run_cfg[@]}" --distance-m 1000 --out "$work/km.mcap" --force >> "$work/run"
  wall "$bin" report "$work/km.mcap" --out "$work/km.html" --force >> "$work/report"
  echo "rep $i (wall cpu) s: run 1 km $(tail -1 "$work/run"), report $(tail -1 "$work/report")"
done
for col in 1 2; do
  what=$([ $col = 1 ] && echo wall || echo cpu)
  echo "median $what: run 1 km $(median $col < "$work/run") s, report $(median $col < "$work/report") s"
done
echo "1 km recording: $(stat -c %s "$work/km.mcap") bytes; report: $(stat -c %s "$work/km.html") bytes"
