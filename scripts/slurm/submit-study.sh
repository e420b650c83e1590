#!/usr/bin/env bash
# Submits an rt-runner study as a Slurm job array of N shards plus a merge job that runs
# only when every shard succeeded (afterok). Prints the merge job's id.
#
#   scripts/slurm/submit-study.sh N STUDY OUT [RT_RUNNER]
#
# OUT must be on storage every node sees (the shards write OUT/shard-K-of-N.csv).
set -euo pipefail
N="$1"; STUDY="$(realpath "$2")"; OUT="$(realpath -m "$3")"
RT_RUNNER="$(realpath "${4:-target/release/rt-runner}")"
HERE="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$OUT"
ARRAY=$(sbatch --parsable --chdir="$OUT" --array=0-$((N - 1)) \
    "$HERE/study.sbatch" "$RT_RUNNER" "$STUDY" "$OUT")
sbatch --parsable --chdir="$OUT" --job-name=halfcar-study-merge \
    --dependency=afterok:"$ARRAY" --output=merge-%j.out \
    --wrap="\"$RT_RUNNER\" study merge \"$OUT\" --study \"$STUDY\""
