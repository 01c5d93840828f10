#!/usr/bin/env bash
# Runs every test: unit, property, end-to-end, the Python-peer checks and the vcan tests
# (natively where the kernel has CAN, else in the QEMU test VM).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
tests/setup.sh
export HITCHBENCH_PYTHON="$root/.venv/bin/python"
exec cargo nextest run --workspace --no-fail-fast --profile ci
