#!/usr/bin/env bash
# Reproduces the bundled checkpoint: stage 1 (projection only, frame pairs), then stage 2
# (everything, planning + frame pairs) from it. Usage: scripts/train_bundled.sh TRAIN_JSONL_GZ OUT
set -euo pipefail
train=${1:?train split, e.g. ../shared/alfred/train.jsonl.gz}
out=${2:?output folder}
bin=target/release/scene-llm
# Keep glibc from returning every large tensor buffer to the kernel: without this, long runs were
# seen spending most of their time in page faults (system CPU), 1.3 s/step becoming 8–10 s/step.
export MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=4294967296 MALLOC_TOP_PAD_=268435456
cargo build --release -p agent
$bin train --data "$train" --out "$out/stage1" --stage 1 --steps 100 --batch 16 --lr 1e-3 --checkpoint-every 50
mkdir -p "$out/stage2"
# The generated pairs and features are the same for both stages.
for f in pairs.jsonl features.safetensors; do
  [ -e "$out/stage2/$f" ] || cp "$out/stage1/$f" "$out/stage2/$f"
done
$bin train --data "$train" --out "$out/stage2" --stage 2 --init "$out/stage1" \
  --steps "${STEPS:-1800}" --batch 16 --lr 1e-3 --checkpoint-every 250
