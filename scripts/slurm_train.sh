#!/usr/bin/env bash
# Requeue-safe SLURM launcher for `pixarmesh train`: one task per GPU, any number of nodes.
#
#   sbatch --nodes 1 --gpus-per-node 8 --ntasks-per-node 8 scripts/slurm_train.sh \
#       configs/front3d/edgerunner/stage1.yaml [section.key=value ...]
#
# The run directory is derived from the job (runs/<job name>-<job id>), so a requeued job finds its own
# checkpoints and resumes. SLURM sends SIGUSR1 two minutes before the time limit (--signal below);
# every rank saves and exits with code 3, and the job requeues itself. Override the run directory with
# RUN_DIR=... if several jobs should share one.
#SBATCH --job-name=pixarmesh
#SBATCH --signal=USR1@120
#SBATCH --requeue
#SBATCH --open-mode=append
# the log goes to the submission folder: SLURM does not create missing folders, and runs/ is not in git
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail

CONFIG=${1:?usage: sbatch scripts/slurm_train.sh CONFIG [overrides...]}
shift
RUN_DIR=${RUN_DIR:-runs/${SLURM_JOB_NAME:-pixarmesh}-${SLURM_JOB_ID:-local}}
PY=${PY:-.venv/bin/python}
MASTER_ADDR=$(scontrol show hostnames "${SLURM_JOB_NODELIST}" | head -n 1)
MASTER_PORT=${MASTER_PORT:-$((20000 + SLURM_JOB_ID % 20000))}
export MASTER_ADDR MASTER_PORT

set +e
srun --kill-on-bad-exit=0 bash -c '
  export RANK=$SLURM_PROCID WORLD_SIZE=$SLURM_NTASKS LOCAL_RANK=$SLURM_LOCALID
  exec "$0" -m pixarmesh train --config "$1" train.run_dir="$2" "${@:3}"
' "$PY" "$CONFIG" "$RUN_DIR" "$@"
rc=$?
set -e
if [ "$rc" -eq 3 ]; then
  echo "preempted: checkpoint saved in $RUN_DIR; requeueing job $SLURM_JOB_ID"
  scontrol requeue "$SLURM_JOB_ID"
fi
exit "$rc"
