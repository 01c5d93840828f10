#!/bin/bash
# A battery over a parameter grid as a Slurm job array: task I runs slice I/N
# (deploy/run-shard.sh reads SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT).
#   sbatch deploy/slurm/battery-grid.sbatch        # from the project folder
#   sbatch --dependency=afterok:<jobid> --wrap 'hitchbench merge results/shard-*.json --out results/merged.json'
#SBATCH --job-name=hitchbench-grid
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --mem=1G
#SBATCH --time=00:30:00
#SBATCH --output=results/slurm-%A_%a.out
set -euo pipefail
export GRID="${GRID:-draft_gain_per_ref=0.1..1.5:8,slip_gain_per_slip=1..4:4}"
export JOBS="${SLURM_CPUS_PER_TASK:-2}"
# sbatch runs a copy of this script from its spool folder: call the project's by the submit folder.
exec "${SLURM_SUBMIT_DIR:-.}/deploy/run-shard.sh"
