#!/usr/bin/env bash
# The figures of README.md and BENCHMARKS.md for the bundled checkpoint on the bundled
# valid_seen (820 episodes): static HLP and parameters accuracy for the three planners (and with
# the true "I saw", on the reworded goals, and without the goal constraint), the model's own "I
# saw", then the agent loop with the oracle plan and with Scene-LLM (all 820; with and without
# the goal constraint), and the paper's two ablations on every fourth episode,
# each timed on every core.
# Usage: scripts/eval_bundled.sh [OUT]   (default runs/eval-bundled)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/eval-bundled}
mkdir -p "$out"
rm -f "$out"/eval-*.jsonl   # timings are of fresh runs
cargo build --release --bin scene-llm
bin=target/release/scene-llm
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
timed() {
    local name=$1; shift
    local start end
    start=$(date +%s.%N)
    "$@" > "$out/$name.txt" 2> "$out/$name.err"
    end=$(date +%s.%N)
    echo "$name: wall_s=$(echo "$end - $start" | bc)"
    head -1 "$out/$name.txt"
}
for p in scene-llm text-only symbolic; do
    timed "hlp-$p" $bin plan --planner "$p" --json "$out/hlp-$p.json"
done
# The decoder free to leave the goal parser's reading (planner::goal_steps).
timed hlp-free $bin plan --no-goal-constraint --json "$out/hlp-free.json"
# The model's own place before each pickup, where the look-around showed the object elsewhere.
timed hlp-no-seen-places $bin plan --no-seen-places --json "$out/hlp-no-seen-places.json"
# The simulator's "I saw" instead of the model's own (an upper bound), the reworded goals
# beside their original words, and the model's own "I saw" against the truth.
timed hlp-true-saw $bin plan --true-description --json "$out/hlp-true-saw.json"
timed hlp-reworded $bin plan --goals data/paraphrases/valid_seen.jsonl --json "$out/hlp-reworded.json"
timed describe $bin describe --json "$out/describe.json"
timed eval-oracle $bin eval --planner oracle --workers "$(nproc)" \
    --results "$out/eval-oracle.jsonl" --json "$out/eval-oracle.json"
timed eval-scene-llm $bin eval --workers "$(nproc)" \
    --results "$out/eval-scene-llm.jsonl" --json "$out/eval-scene-llm.json"
timed eval-free $bin eval --workers "$(nproc)" --no-goal-constraint \
    --results "$out/eval-free.jsonl" --json "$out/eval-free.json"
timed eval-no-seen-places $bin eval --workers "$(nproc)" --no-seen-places \
    --results "$out/eval-no-seen-places.jsonl" --json "$out/eval-no-seen-places.json"
# The ablations on every fourth episode (205), beside the full loop on the same episodes.
for variant in "" --no-egocentric-update --no-scene-update; do
    name=eval-quarter${variant:+-${variant#--no-}}
    timed "$name" $bin eval --workers "$(nproc)" --shard 0/4 $variant \
        --results "$out/$name.jsonl" --json "$out/$name.json"
done
