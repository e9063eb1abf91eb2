#!/usr/bin/env bash
# Copy what inference needs from a training folder into a bundled checkpoint folder: the
# weights, state and tokenizer of the set that OUT/latest names (or of OUT itself, for a flat
# checkpoint), the goal parser and the loss picture; the optimiser moments stay behind.
# Usage: scripts/bundle_checkpoint.sh OUT DEST   (e.g. runs/bundled/goal-parse data/model)
set -euo pipefail
out=${1:?training folder}
dest=${2:?destination folder}
set_dir=$out
[ -f "$out/latest" ] && set_dir="$out/$(cat "$out/latest")"
mkdir -p "$dest"
for f in llm.safetensors projector.safetensors goal_projector.safetensors state.json tokenizer.json; do
    [ -f "$set_dir/$f" ] && cp "$set_dir/$f" "$dest/"
done
for f in goal_parser.safetensors goal_parser.json loss.png; do
    [ -f "$out/$f" ] && cp "$out/$f" "$dest/"
done
du -sh "$dest"
