#!/usr/bin/env bash
# Real-time figures on vcan in the test VM: `hitchbench plant` (real time, 100 Hz and 1 kHz, 60 s
# each) against `hitchbench ecu` as a second process, then a 20 s lockstep run across the two
# processes. Prints one JSON summary per run: `timing` (lateness p50/p99/max, overruns, skipped)
# and `ecu_to_plant_latency` (ECU frame kernel receive time -> the plant's next transmission).
#
#   crates/service/benches/rt-vm.sh [BIN]      (BIN default: $CARGO_TARGET_DIR or target, release)
#
# Re-executes itself inside tests/vm/run-in-vm.sh unless the kernel already has vcan0.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
bin="${1:-${CARGO_TARGET_DIR:-$root/target}/release/hitchbench}"
secs="${HITCHBENCH_RT_SECS:-60}"
if ! ip link show vcan0 >/dev/null 2>&1; then
  exec "$root/tests/vm/run-in-vm.sh" --timeout $((secs * 3 + 200)) --env HITCHBENCH_RT_SECS -- "$0" "$bin"
fi
work="$(mktemp -d)"
printf '[run]\nstep_s = 0.001\n' > "$work/1khz.toml"
"$bin" --log warn ecu --iface vcan0 --clock auto 2>"$work/ecu.log" &
ecu=$!
trap 'kill $ecu 2>/dev/null || true' EXIT
sleep 1
echo "== real time 100 Hz, ${secs} s"
"$bin" --log warn plant --iface vcan0 --duration-s "$secs" --json --out "$work/rt100.mcap"
echo "== real time 1 kHz, ${secs} s"
"$bin" --log warn plant --iface vcan0 --config "$work/1khz.toml" --duration-s "$secs" --json --out "$work/rt1k.mcap"
kill $ecu; wait $ecu 2>/dev/null || true
"$bin" --log warn ecu --iface vcan0 --clock auto 2>"$work/ecu2.log" &
ecu=$!
sleep 1
echo "== lockstep across processes, 20 s simulated"
"$bin" --log warn plant --iface vcan0 --lockstep --duration-s 20 --json --out "$work/ls.mcap"
