#!/usr/bin/env bash
# One shard of an aptrial trial per array task: task I of an array 0..N-1 runs
# `aptrial run TRIAL --shard I/N` into ROOT/shard-I-of-N. Submitted by submit.sh; by hand:
#
#   sbatch --array=0-99 scripts/slurm/shards.sbatch TRIAL ROOT [aptrial run options...]
#
# The backend is APTRIAL_BACKEND, `auto` by default (the task's GPU when it has one, else its
# CPUs); give each task a GPU with `--gres=gpu:1` (or SBATCH_GRES=gpu:1) where the cluster has
# them. Every shard of a merge must run on the same backend and precision. APTRIAL names the
# binary (default: aptrial on PATH).
#SBATCH --job-name=aptrial-shard
#SBATCH --output=aptrial-shard-%A_%a.out
#SBATCH --cpus-per-task=1
set -euo pipefail
trial=${1:?usage: shards.sbatch TRIAL ROOT [aptrial run options]}
root=${2:?usage: shards.sbatch TRIAL ROOT [aptrial run options]}
shift 2
: "${SLURM_ARRAY_TASK_ID:?submit as an array: sbatch --array=0-(N-1) ...}"
if [ "${SLURM_ARRAY_TASK_MIN:-0}" != 0 ] || [ $((SLURM_ARRAY_TASK_MAX + 1)) != "$SLURM_ARRAY_TASK_COUNT" ]; then
    echo "shards.sbatch: the array must be 0-(N-1) without gaps, found ${SLURM_ARRAY_TASK_MIN}-${SLURM_ARRAY_TASK_MAX} (${SLURM_ARRAY_TASK_COUNT} tasks)" >&2
    exit 2
fi
n=$SLURM_ARRAY_TASK_COUNT
i=$SLURM_ARRAY_TASK_ID
threads=${SLURM_CPUS_PER_TASK:-1}
exec "${APTRIAL:-aptrial}" run "$trial" --shard "$i/$n" --out "$root/shard-$i-of-$n" \
    --backend "${APTRIAL_BACKEND:-auto}" --threads "$threads" --quiet "$@"
