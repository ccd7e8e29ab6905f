#!/usr/bin/env bash
# Runs a trial as N shards on a Slurm cluster and merges them: an array job of N tasks
# (shards.sbatch) and a merge job that waits for all of them (merge.sbatch,
# --dependency=afterok). Prints the two job ids.
#
#   scripts/slurm/submit.sh TRIAL N OUT [aptrial run options...]
#
# The shards go to OUT/shards/, the merged result to OUT. sbatch's own settings come from its
# environment: SBATCH_PARTITION, SBATCH_ACCOUNT, SBATCH_TIMELIMIT, SBATCH_GRES=gpu:1 (a GPU per
# shard), and so on. APTRIAL is the binary the jobs run (default: aptrial on PATH; give an
# absolute path the compute nodes can reach).
set -euo pipefail
trial=${1:?usage: submit.sh TRIAL N OUT [aptrial run options]}
n=${2:?usage: submit.sh TRIAL N OUT [aptrial run options]}
out=${3:?usage: submit.sh TRIAL N OUT [aptrial run options]}
shift 3
case $n in
    '' | *[!0-9]*) echo "submit.sh: N must be a shard count, found '$n'" >&2; exit 2 ;;
esac
here=$(cd "$(dirname "$0")" && pwd)
trial=$(cd "$(dirname "$trial")" && pwd)/$(basename "$trial")
mkdir -p "$out/shards"
out=$(cd "$out" && pwd)
array=$(sbatch --parsable --array="0-$((n - 1))" --chdir="$out/shards" \
    "$here/shards.sbatch" "$trial" "$out/shards" "$@")
array=${array%%;*}
merge=$(sbatch --parsable --dependency="afterok:$array" --kill-on-invalid-dep=yes --chdir="$out" \
    "$here/merge.sbatch" "$out/shards" "$n" "$out")
merge=${merge%%;*}
echo "shards: job $array (array 0-$((n - 1))); merge: job $merge, after all shards succeed"
echo "$array $merge" > "$out/slurm-jobs"
