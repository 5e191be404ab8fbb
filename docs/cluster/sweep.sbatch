#!/usr/bin/env bash
# A sweep on a Slurm cluster: one array task per shard, then one merge job.
#
#   sbatch --array=1-16 docs/cluster/sweep.sbatch sweeps/current.toml
#   # when the array is done (or chain it: see the end of this file):
#   cosim sweep merge --out runs/sweeps/current runs/sweeps/current/shard-*-of-16
#
# Every task runs exactly `cosim sweep FILE --shard I/N`, I = SLURM_ARRAY_TASK_ID and
# N = SLURM_ARRAY_TASK_COUNT; a shard's rows are a deterministic slice, so a failed task is
# rerun alone (sbatch --array=7 …) and the merge equals a single-machine run byte for byte.
# The folder of the repository (with `cosim` built: cargo build --release -p cosim) must be
# visible on the compute nodes, or set COSIM to the binary's path.
#SBATCH --job-name=cosim-sweep
#SBATCH --cpus-per-task=4
#SBATCH --time=00:30:00
#SBATCH --output=cosim-sweep-%A_%a.log
set -euo pipefail
sweep="${1:?usage: sbatch --array=1-N sweep.sbatch SWEEP.toml [OUT_DIR]}"
name="$(basename "$sweep" .toml)"
out="${2:-runs/sweeps/$name}"
cosim="${COSIM:-target/release/cosim}"
i="${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=1-N}"
n="${SLURM_ARRAY_TASK_COUNT:?run as a job array: sbatch --array=1-N}"
"$cosim" sweep "$sweep" --quiet --shard "$i/$n" --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --out "$out/shard-$i-of-$n"
# Chained merge, run once after the whole array:
#   jid=$(sbatch --parsable --array=1-16 docs/cluster/sweep.sbatch sweeps/current.toml)
#   sbatch --dependency=afterok:$jid --wrap \
#     "target/release/cosim sweep merge --out runs/sweeps/current runs/sweeps/current/shard-*-of-16"
