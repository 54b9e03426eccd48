#!/bin/bash
# The paper's ball first pass (7,260 pre-grasps x 10 repeats) as a Slurm
# job array: each task collects one shard into the shared directory
# $HANDFUL_OUT; `handful collect` reads its shard from
# SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT.
#
#   sbatch deploy/slurm/collect.sbatch
#   # when every task has ended:
#   handful collect --merge "$HANDFUL_OUT"
#
# Other runs: give their flags after the script, e.g.
#   HANDFUL_OUT=$PWD/data/cube-pass1 sbatch deploy/slurm/collect.sbatch --objects cube --count 250 --seed 7
# (one run per directory: a task refuses a directory holding another run).
# A task that fails or is preempted is run again with the same command
# (sbatch --array=<its id> ...): it resumes from its complete files.
#SBATCH --job-name=handful-collect
#SBATCH --array=1-16
#SBATCH --cpus-per-task=8
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --output=handful-collect-%A_%a.log

set -euo pipefail
: "${HANDFUL_OUT:=$PWD/data/ball-pass1}"
mkdir -p "$HANDFUL_OUT"
if [ $# -eq 0 ]; then
  set -- --objects ball --seed 7
fi
exec handful collect --jobs "${SLURM_CPUS_PER_TASK:-8}" --out "$HANDFUL_OUT" "$@"
