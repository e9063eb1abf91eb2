#!/usr/bin/env bash
# Copy what inference needs from a training folder into a bundled checkpoint folder: the
# weights, state and tokenizer of the set that OUT/latest names (or of OUT itself, for a flat
# checkpoint), its LoRA adapter, the goal parser, the "I saw" draft and the loss (picture,
# loss.csv, valid.csv); the optimiser moments stay behind. A checkpoint on a pretrained base
# names it as base/FILE, beside the bundle: scripts/fetch_base.sh DEST puts it there (it is not
# committed).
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
if [ -d "$set_dir/adapter" ]; then
    mkdir -p "$dest/adapter"
    cp "$set_dir"/adapter/* "$dest/adapter/"
fi
for f in goal_parser.safetensors goal_parser.json saw_draft.json loss.png loss.csv valid.csv; do
    [ -f "$out/$f" ] && cp "$out/$f" "$dest/"
done
# A pretrained base: its path made relative to the bundle (base/FILE), its digests kept.
python3 - "$dest/state.json" <<'PY'
import json, os, sys
path = sys.argv[1]
state = json.load(open(path))
backbone = state.get("backbone", {})
if backbone.get("kind") in ("gguf", "hf") and os.path.isabs(backbone["path"]):
    name = os.path.basename(backbone["path"].rstrip("/"))
    backbone["path"] = "base/" + name if backbone["kind"] == "gguf" else "base"
    json.dump(state, open(path, "w"), indent=2)
    print(f"base named as {backbone['path']} (fetch it with scripts/fetch_base.sh)")
PY
if grep -q '"kind": *"\(gguf\|hf\)"' "$dest/state.json"; then
    printf 'base/\n' > "$dest/.gitignore"
fi
du -sh "$dest"
