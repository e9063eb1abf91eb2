#!/usr/bin/env bash
# One shard of a scene-llm evaluation, as a task of a Slurm job array (submit.sh submits it).
#   sbatch --array=0-$((N-1)) eval.sbatch RUN N [EVAL FLAGS…]
# Task i runs `scene-llm eval --shard i/N --resume --results RUN/shard-i.jsonl EVAL FLAGS`. A
# requeued or pre-empted task starts this script again and --resume goes on from the episodes
# already in its file: a finished episode is never run twice, a cut one is run again.
#SBATCH --job-name=scene-llm-eval
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --cpus-per-task=1
# With --env thor each task drives one AI2-THOR (Unity) process and wants a GPU: submit.sh adds
# --gres=gpu:1 (SCENE_LLM_GRES overrides it), or set it here:
##SBATCH --gres=gpu:1
set -euo pipefail
run=${1:?results folder}
shards=${2:?number of shards}
shift 2
i=${SLURM_ARRAY_TASK_ID:?run this as a job array (sbatch --array=0-$((shards - 1)))}
bin=${SCENE_LLM:-scene-llm}
workers=()
# One worker per CPU the task was given, unless the flags say otherwise.
[[ " $* " == *" --workers "* ]] || workers=(--workers "${SLURM_CPUS_PER_TASK:-1}")
echo "$(date -Is) task $i/$shards on $(hostname -s), restart ${SLURM_RESTART_COUNT:-0}"
exec "$bin" eval --shard "$i/$shards" --resume --results "$run/shard-$i.jsonl" \
  "${workers[@]}" "$@"
