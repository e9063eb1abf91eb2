#!/usr/bin/env bash
# Submit a scene-llm evaluation to Slurm: a job array with one task per shard, and a merge job
# that runs after it (afterany) and writes RUN/results.jsonl and RUN/summary.json.
#   scripts/slurm/submit.sh [--shards N] [--cpus C] [--partition P] RUN [EVAL FLAGS…]
# e.g. scripts/slurm/submit.sh --shards 8 runs/slurm -- --sample 200 --no-scene-update
# Submitting the same RUN again goes on: every shard resumes from its file (finished shards
# end at once) and the merge runs again. Prints "array JOBID" and "merge JOBID".
# SCENE_LLM: the binary (default: scene-llm on PATH, else target/release/scene-llm);
# SCENE_LLM_GRES: the GPUs of a task with --env thor (default gpu:1).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
shards=4 cpus=1 partition=()
while [ $# -gt 0 ]; do
  case $1 in
    --shards) shards=$2; shift 2 ;;
    --cpus) cpus=$2; shift 2 ;;
    --partition) partition=(--partition "$2"); shift 2 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) break ;;
  esac
done
run=${1:?usage: submit.sh [--shards N] [--cpus C] [--partition P] RUN [EVAL FLAGS…]}
shift
[ "${1:-}" = "--" ] && shift
[[ $shards =~ ^[1-9][0-9]*$ ]] || { echo "--shards $shards: not a positive number" >&2; exit 2; }
bin=${SCENE_LLM:-$(command -v scene-llm || echo "$here/../../target/release/scene-llm")}
[ -x "$bin" ] || { echo "no scene-llm binary at $bin (build it, or set SCENE_LLM)" >&2; exit 2; }
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
mkdir -p "$run/slurm"
run=$(cd "$run" && pwd)
gres=()
[[ " $* " == *" --env thor "* ]] && gres=(--gres "${SCENE_LLM_GRES:-gpu:1}")
array=$(sbatch --parsable "${partition[@]}" "${gres[@]}" --array "0-$((shards - 1))" \
  --cpus-per-task "$cpus" --output "$run/slurm/shard-%a.out" \
  --export "ALL,SCENE_LLM=$bin" "$here/eval.sbatch" "$run" "$shards" "$@")
array=${array%%;*}
merge=$(sbatch --parsable "${partition[@]}" --dependency "afterany:$array" \
  --output "$run/slurm/merge.out" --export "ALL,SCENE_LLM=$bin" \
  "$here/merge.sbatch" "$run" "$shards")
merge=${merge%%;*}
echo "array $array"
echo "merge $merge"
