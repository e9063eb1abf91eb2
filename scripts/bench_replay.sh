#!/usr/bin/env bash
# Times the expert replay of ALFRED train (6,574 trajectories) in the built-in simulator:
# geometric visibility (no occlusion) on one thread (the baseline) and on every core, three runs
# each; ray-cast visibility (the default) on every core, three runs; then the earlier
# render-based rule on every core once. Needs the train split.
set -euo pipefail
cd "$(dirname "$0")/.."
TRAIN=${1:-../shared/alfred/train.jsonl.gz}
cargo build --release --bin scene-llm
BIN=target/release/scene-llm
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
timed() {
    local start end
    start=$(date +%s.%N)
    "$@" 2>/dev/null | tail -1
    end=$(date +%s.%N)
    echo "  wall_s=$(echo "$end - $start" | bc)"
}
for threads in 1 "$(nproc)"; do
    for run in 1 2 3; do
        echo "visibility=geometric threads=$threads run=$run"
        RAYON_NUM_THREADS=$threads timed "$BIN" replay --visibility geometric --data "$TRAIN"
    done
done
for run in 1 2 3; do
    echo "visibility=rays threads=$(nproc) run=$run"
    timed "$BIN" replay --visibility rays --data "$TRAIN"
done
echo "visibility=rendered threads=$(nproc) run=1"
timed "$BIN" replay --visibility rendered --data "$TRAIN"
