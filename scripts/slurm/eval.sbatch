#!/bin/bash
# eval.sbatch: a spotter evaluation as a Slurm job array; array task i runs shard i of N (N: the array's size)
# into OUT/shard-i-of-N/. Submit it from the directory the relative paths are relative to (a checkout):
#   sbatch scripts/slurm/eval.sbatch
#   SPOTTER_CONFIG=configs/vlm-chat.toml SPOTTER_OUT=/shared/run-1 SPOTTER_LANES=32 sbatch scripts/slurm/eval.sbatch
#   sbatch --array=0-3 --cpus-per-task=2 --mem=4G scripts/slurm/eval.sbatch --arms alone,spotter
# Options on sbatch's command line override the #SBATCH lines; words after the script are spotter run's flags.
# The environment (sbatch passes the submitter's on):
#   SPOTTER_BIN     the spotter program (spotter, from PATH)
#   SPOTTER_CONFIG  the config (configs/tabletop.toml)
#   SPOTTER_SET     the episode set (the config's [run] set)
#   SPOTTER_OUT     the results directory, shared by every task (the config's [run] out)
#   SPOTTER_LANES   episodes at once per task (the config's [run] lanes)
#   SPOTTER_SHARDS  the shard count (the array's size); set it to rerun some shards of a finished array:
#                     SPOTTER_SHARDS=16 sbatch --array=7 scripts/slurm/eval.sbatch   (shard 7 resumes)
# Then: spotter summary OUT   (every shard merges; the tables equal one unsharded run's)
#SBATCH --job-name=spotter-eval
#SBATCH --array=0-15
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=12:00:00
#SBATCH --output=spotter-eval-%A_%a.log
set -euo pipefail
index=${SLURM_ARRAY_TASK_ID:?not an array task: submit with sbatch (the #SBATCH --array line, or --array=0-N)}
# The index is the shard itself, not its offset in the array: a rerun of shard 7 alone is --array=7.
shards=${SPOTTER_SHARDS:-$SLURM_ARRAY_TASK_COUNT}
if ((index >= shards)); then
  echo "eval.sbatch: array task $index is not a shard of $shards: submit --array=0-$((shards - 1)), or, to rerun" \
    "some shards of a larger array, set SPOTTER_SHARDS to its size" >&2
  exit 2
fi
args=(run --config "${SPOTTER_CONFIG:-configs/tabletop.toml}" --shard "$index/$shards")
if [[ -n ${SPOTTER_SET:-} ]]; then args+=(--set "$SPOTTER_SET"); fi
if [[ -n ${SPOTTER_OUT:-} ]]; then args+=(--out "$SPOTTER_OUT"); fi
if [[ -n ${SPOTTER_LANES:-} ]]; then args+=(--lanes "$SPOTTER_LANES"); fi
# A job step, so that scancel and the time limit reach spotter (SIGTERM: it writes the episodes in flight and
# exits 1; submitting again resumes). Slurm 22.05's srun does not take --cpus-per-task from the job: without it the
# step, and every lane, could be bound to one CPU.
exec srun --ntasks=1 --cpus-per-task="${SLURM_CPUS_PER_TASK:-1}" "${SPOTTER_BIN:-spotter}" "${args[@]}" "$@"
