#!/usr/bin/env bash
# Issue 35's comparison on `eval --sample 140 --seed 0` for the bundled SmolLM2 (data/smollm2, its
# base fetched by scripts/fetch_base.sh): its best options (the bundled goal parser borrowed),
# its own reading (no parser, no constraint), and the paper's two ablations with its best
# options (text-only is static only: `plan --planner text-only`). Each run appends every
# finished episode to OUT/NAME.jsonl and resumes (--resume), so the script can be started again
# after a stop; a failed run is reported and the next one goes on. About 45 min a run on the
# 2-core machine.
# Usage: [OUT=DIR] scripts/compare_smollm2.sh   (after cargo build --release -p agent)
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-runs/cmp140}
mkdir -p "$out"
run() {
    local name=$1
    shift
    target/release/scene-llm eval --checkpoint data/smollm2 --sample 140 --seed 0 --workers 1 \
        --resume --results "$out/$name.jsonl" "$@" > "$out/$name.log" 2>&1 ||
        echo "$name failed: see $out/$name.log" >&2
    tail -n 9 "$out/$name.log"
}
run best --goal-parser-from data/model
run own
run no-ego --goal-parser-from data/model --no-egocentric-update
run no-scene --goal-parser-from data/model --no-scene-update
