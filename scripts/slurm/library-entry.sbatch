#!/bin/bash
# One policy-library entry per Slurm array task. Submitted by
# `wrenchpilot-sitl library build --slurm`, which passes the jobs file
# (DIR/slurm/jobs.tsv: per line an airframe file and an entry directory,
# tab-separated) and the training flags, and sets WRENCHPILOT_SITL to its own
# binary. Task K trains line K+1. Each task is idempotent: a finished entry is
# returned as it is, a half-trained one resumes at its first unfinished seed.
# The defaults below suit one entry (3 seeds, 1024 environments); override
# them with `library build --slurm --sbatch-args "..."`.
#SBATCH --job-name=wrenchpilot-library
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=04:00:00
set -euo pipefail
jobs_file=${1:?usage: library-entry.sbatch JOBS_FILE [train-entry flags]}
shift
: "${SLURM_ARRAY_TASK_ID:?not inside a Slurm job array}"
: "${WRENCHPILOT_SITL:?set WRENCHPILOT_SITL to the wrenchpilot-sitl binary}"
line=$(sed -n "$((SLURM_ARRAY_TASK_ID + 1))p" "$jobs_file")
if [ -z "$line" ]; then
    echo "no line $((SLURM_ARRAY_TASK_ID + 1)) in $jobs_file" >&2
    exit 2
fi
IFS=$'\t' read -r airframe entry <<<"$line"
# The training's thread pool takes the CPUs Slurm gave the task, not the node's.
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
echo "$(hostname) task ${SLURM_ARRAY_TASK_ID}: entry ${entry} from ${airframe}"
exec "$WRENCHPILOT_SITL" library train-entry --airframe "$airframe" --out "$entry" "$@"
