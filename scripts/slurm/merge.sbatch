#!/usr/bin/env bash
# The merge of a scene-llm evaluation's shards (submit.sh submits it after the array, with
# --dependency=afterany, so it runs however the tasks ended).
#   sbatch merge.sbatch RUN N
# Writes RUN/results.jsonl and RUN/summary.json. A shard with no file, a shard short of its
# episodes, or files that overlap are named, and the job fails instead of summarising fewer
# episodes; run submit.sh again to finish the missing episodes (each shard resumes).
#SBATCH --job-name=scene-llm-merge
#SBATCH --open-mode=append
#SBATCH --cpus-per-task=1
set -euo pipefail
run=${1:?results folder}
shards=${2:?number of shards}
bin=${SCENE_LLM:-scene-llm}
files=()
for ((i = 0; i < shards; i++)); do
  if [ -e "$run/shard-$i.jsonl" ]; then
    files+=("$run/shard-$i.jsonl")
  else
    echo "shard $i/$shards: no file $run/shard-$i.jsonl (the task did not start)" >&2
  fi
done
[ ${#files[@]} -gt 0 ] || { echo "no shard files in $run" >&2; exit 1; }
# merge itself names every shard that is missing or short of episodes.
"$bin" merge "${files[@]}" --out "$run/results.jsonl" --json "$run/summary.json"
