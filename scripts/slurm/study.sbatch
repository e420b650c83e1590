#!/usr/bin/env bash
# One shard of an rt-runner study as a Slurm array task: task K of N runs
# `rt-runner study STUDY --shard K/N --out OUT`. Submit with scripts/slurm/submit-study.sh,
# which also queues the merge after every task succeeded.
#
#   sbatch --array=0-$((N-1)) scripts/slurm/study.sbatch RT_RUNNER STUDY OUT
#
# A failed task leaves its shard missing; `study merge` then names it, and
# `sbatch --array=K scripts/slurm/study.sbatch …` re-runs only that one.
#SBATCH --job-name=halfcar-study
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
RT_RUNNER="$1"; STUDY="$2"; OUT="$3"
K="${SLURM_ARRAY_TASK_ID:?run as an array task}"
N="${SLURM_ARRAY_TASK_COUNT:?run as an array task}"
exec "$RT_RUNNER" study "$STUDY" --shard "$K/$N" --out "$OUT"
