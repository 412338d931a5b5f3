#!/bin/bash
# NRGS workers as a Slurm job array: one `nrgs-worker run` per array task, with as many compute
# threads as the task has CPUs, named after the array job and task, against the coordinator(s)
# in NRGS_COORDINATOR (comma-separated URLs fail over), taking the object store the coordinator
# names. Each worker exits 0 once it finds no work for NRGS_EXIT_WHEN_IDLE seconds, so the array
# ends by itself when the sweep is done.
#
# By hand:  NRGS_COORDINATOR=http://host:8080 NRGS_TOKEN_FILE=~/.nrgs-token \
#           sbatch --array=0-7 --cpus-per-task=4 deploy/slurm/workers.sbatch
# Or:       nrgs-coordinator slurm-submit --workers 8 --cpus-per-task 4 [--dry-run]
# The token comes from the environment sbatch exports (NRGS_TOKEN or NRGS_TOKEN_FILE); it is
# never written into the script.
#SBATCH --job-name=nrgs-workers
#SBATCH --array=0-1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --output=nrgs-worker-%A_%a.log
set -euo pipefail
# nrgs-coordinator slurm-submit writes its settings below this line.
: "${NRGS_COORDINATOR:?set NRGS_COORDINATOR to the coordinator URL(s), comma-separated}"
if [ -z "${NRGS_TOKEN:-}" ] && [ -z "${NRGS_TOKEN_FILE:-}" ]; then
    echo "set NRGS_TOKEN or NRGS_TOKEN_FILE (sbatch exports the environment it runs in)" >&2
    exit 2
fi
exec "${NRGS_WORKER_BIN:-nrgs-worker}" --threads "${SLURM_CPUS_PER_TASK:-1}" run \
    --coordinator "$NRGS_COORDINATOR" \
    --name "slurm-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID:-0}" \
    --exit-when-idle "${NRGS_EXIT_WHEN_IDLE:-120}"
