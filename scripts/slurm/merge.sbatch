#!/usr/bin/env bash
# Merges the N shards in ROOT (ROOT/shard-I-of-N, as shards.sbatch writes them) into OUT:
# the same files as the unsharded run. Submitted by submit.sh with --dependency=afterok on the
# array, so it runs only when every shard succeeded; by hand:
#
#   sbatch --dependency=afterok:ARRAY_JOB_ID scripts/slurm/merge.sbatch ROOT N OUT [aptrial merge options]
#SBATCH --job-name=aptrial-merge
#SBATCH --output=aptrial-merge-%j.out
set -euo pipefail
root=${1:?usage: merge.sbatch ROOT N OUT [aptrial merge options]}
n=${2:?usage: merge.sbatch ROOT N OUT [aptrial merge options]}
out=${3:?usage: merge.sbatch ROOT N OUT [aptrial merge options]}
shift 3
shards=()
for ((i = 0; i < n; i++)); do
    shards+=("$root/shard-$i-of-$n")
done
exec "${APTRIAL:-aptrial}" merge "$out" "${shards[@]}" "$@"
