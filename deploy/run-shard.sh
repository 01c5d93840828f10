#!/bin/sh
# One slice of a battery run (or of a battery over a parameter grid) on a cluster:
# `hitchbench battery --shard I/N --results $RESULTS_DIR/shard-I.json`, with I and N taken from
# the scheduler. Afterwards `hitchbench merge $RESULTS_DIR/shard-*.json` combines the slices
# into the result of the whole run (the same as one unsharded run).
#
#   Kubernetes Indexed Job: I = $JOB_COMPLETION_INDEX, N = $SHARD_COUNT (= spec.completions)
#   Slurm array (--array=0-<N-1>): I = $SLURM_ARRAY_TASK_ID, N = $SLURM_ARRAY_TASK_COUNT
#
# Settings (environment): HITCHBENCH (binary, default `hitchbench` on PATH), BATTERY (default
# bench-configs/battery.toml), GRID (e.g. draft_gain_per_ref=0.1..1.5:8), ECU_CONFIG (preset
# under test), RESULTS_DIR (default results), RECORD_DIR (record every run there; default: no
# recordings), JOBS (runs in parallel per slice; default: the node's cores).
set -eu
index="${JOB_COMPLETION_INDEX:-${SLURM_ARRAY_TASK_ID:-}}"
count="${SHARD_COUNT:-${SLURM_ARRAY_TASK_COUNT:-}}"
if [ -z "$index" ] || [ -z "$count" ]; then
  echo "run-shard.sh: no slice given: set JOB_COMPLETION_INDEX and SHARD_COUNT (Kubernetes)" \
       "or SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT (Slurm)" >&2
  exit 2
fi
results="${RESULTS_DIR:-results}"
mkdir -p "$results"
set -- battery --battery "${BATTERY:-bench-configs/battery.toml}" \
  --shard "$index/$count" --results "$results/shard-$index.json"
if [ -n "${RECORD_DIR:-}" ]; then set -- "$@" --out-dir "$RECORD_DIR/shard-$index"; else set -- "$@" --no-record; fi
if [ -n "${GRID:-}" ]; then set -- "$@" --grid "$GRID"; fi
if [ -n "${ECU_CONFIG:-}" ]; then set -- "$@" --ecu-config "$ECU_CONFIG"; fi
if [ -n "${JOBS:-}" ]; then set -- "$@" --jobs "$JOBS"; fi
exec "${HITCHBENCH:-hitchbench}" "$@"
