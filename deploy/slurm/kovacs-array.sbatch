#!/bin/bash
# One task of a Kovacs run split over a Slurm job array (see README.md).
#
#   sbatch --array=0-3 kovacs-array.sbatch relaxation   # phase 1: steps 1-3 of a slice each
#   sbatch --array=0-3 kovacs-array.sbatch kovacs       # phase 2: step 5 of a slice each
#
# Task i of an array of T tasks (T = SLURM_ARRAY_TASK_COUNT) runs realizations
# floor(i N / T) .. floor((i + 1) N / T) of the N of the protocol, into its own directory
# $KOVACS_WORK/<phase>/task-<i>, and the merges read those directories.
#
# Environment (submit.sh sets it): KOVACSD (the binary), KOVACS_PROTOCOL, KOVACS_SCENE
# (optional), KOVACS_WORK (shared directory), KOVACS_JOBS (simulated rigs per task,
# default SLURM_CPUS_PER_TASK).
#SBATCH --job-name=kovacs
#SBATCH --array=0-3
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail

phase=${1:?usage: kovacs-array.sbatch relaxation|kovacs}
: "${KOVACSD:?}" "${KOVACS_PROTOCOL:?}" "${KOVACS_WORK:?}"
task=${SLURM_ARRAY_TASK_ID:?not in a job array}
count=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX - SLURM_ARRAY_TASK_MIN + 1))}
index=$((task - ${SLURM_ARRAY_TASK_MIN:-0}))
n=$(sed -n 's/^realizations *= *\([0-9]*\).*/\1/p' "$KOVACS_PROTOCOL" | head -1)
[ -n "$n" ] || { echo "no realizations = N in $KOVACS_PROTOCOL" >&2; exit 2; }
a=$((index * n / count))
b=$(((index + 1) * n / count))
if [ "$a" -ge "$b" ]; then
    echo "task $index of $count: no realizations of $n left; nothing to do"
    exit 0
fi
out="$KOVACS_WORK/$phase/task-$index"
mkdir -p "$out"
args=(run --phase "$phase" --realizations "$a..$b" --protocol "$KOVACS_PROTOCOL"
      --out "$out" --jobs "${KOVACS_JOBS:-${SLURM_CPUS_PER_TASK:-1}}")
[ -n "${KOVACS_SCENE:-}" ] && args+=(--scene "$KOVACS_SCENE")
[ "$phase" = kovacs ] && args+=(--plan "$KOVACS_WORK/plan/plan.json")
echo "task $index of $count on $(hostname): realizations $a..$b of $n, phase $phase"
exec "$KOVACSD" "${args[@]}"
