#!/bin/bash
# Submits a whole split Kovacs run as four dependent Slurm jobs (see README.md):
#   phase-1 array -> relaxation merge -> phase-2 array -> final merge.
# Usage: submit.sh PROTOCOL WORKDIR [TASKS] [SCENE]
# Prints the job id of the final merge; results.json lands in WORKDIR/results.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
protocol=$(realpath "${1:?usage: submit.sh PROTOCOL WORKDIR [TASKS] [SCENE]}")
work=$(realpath -m "${2:?usage: submit.sh PROTOCOL WORKDIR [TASKS] [SCENE]}")
tasks=${3:-4}
scene=${4:+$(realpath "$4")}
kovacsd=${KOVACSD:-$(command -v kovacsd)}
mkdir -p "$work/logs"
export KOVACSD="$kovacsd" KOVACS_PROTOCOL="$protocol" KOVACS_WORK="$work" KOVACS_SCENE="$scene"
common=(--parsable --chdir "$work/logs" --export=ALL)
last=$((tasks - 1))

relax=$(sbatch "${common[@]}" --array="0-$last" "$here/kovacs-array.sbatch" relaxation)
plan=$(sbatch "${common[@]}" --job-name=kovacs-plan --dependency="afterok:$relax" \
    --output=%x-%j.out --wrap "'$kovacsd' merge --phase relaxation '$work'/relaxation/task-* --out '$work/plan'")
kovacs=$(sbatch "${common[@]}" --dependency="afterok:$plan" --array="0-$last" \
    "$here/kovacs-array.sbatch" kovacs)
final=$(sbatch "${common[@]}" --job-name=kovacs-merge --dependency="afterok:$kovacs" \
    --output=%x-%j.out --wrap "'$kovacsd' merge '$work'/kovacs/task-* --plan '$work/plan/plan.json' --out '$work/results'")
echo "submitted: relaxation array $relax, plan $plan, kovacs array $kovacs, merge $final" >&2
echo "$final"
