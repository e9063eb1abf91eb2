#!/usr/bin/env bash
# Reproduces the bundled checkpoint (data/model), as it was made:
#   1. stage 1, 100 steps: projection only, frame pairs, coarse 3D tokens (0.5 m, most points);
#   2. stage 2, 1,800 steps from it: everything, plan sequences + frame pairs, coarse tokens;
#   3. stage 2 continued on a schedule of 3,600 steps at a peak of 5e-4, paused at step 2,100;
#   4. stage 2 from those weights on the paper's tokens (0.18 m, classes first), 1,300 steps;
#   5. stage 2 from those weights reading the goal as goal tokens (the frozen 8-bit MiniLM of
#      data/encoder) and the grounded "I saw" texts: a fresh goal projection, 1,200 steps (its
#      schedule was shortened twice while it ran, at steps 100 and 200; replayed as it ran);
#   6. stage 2 from those weights with the goal parser (heads over the goal tokens' states,
#      fitted in seconds on the train goals) writing its sentence into every planning prompt,
#      1,000 steps;
#   7. stage 2 from those weights adding the loop's own queries (every train trajectory replayed
#      with the scene memory fed each frame, up to 6 queries each, 30% of the planning slots),
#      the goal parser fitted again, 800 steps.
# Then scripts/bundle_checkpoint.sh "$out/loop" data/model copies what inference needs.
# Usage: scripts/train_bundled.sh TRAIN_JSONL_GZ OUT
set -euo pipefail
train=${1:?train split, e.g. ../shared/alfred/train.jsonl.gz}
out=${2:?output folder}
bin=target/release/scene-llm
# Keep glibc from returning every large tensor buffer to the kernel: without this, long runs were
# seen spending most of their time in page faults (system CPU), 1.3 s/step becoming 8–10 s/step.
export MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=4294967296 MALLOC_TOP_PAD_=268435456
cargo build --release -p agent
$bin train --data "$train" --out "$out/stage1" --stage 1 --tokens coarse --steps 100 --batch 16 \
  --lr 1e-3 --checkpoint-every 50
mkdir -p "$out/stage2"
# The generated pairs and features are the same for both stages.
for f in pairs.jsonl features.safetensors; do
  [ -e "$out/stage2/$f" ] || cp "$out/stage1/$f" "$out/stage2/$f"
done
$bin train --data "$train" --out "$out/stage2" --stage 2 --init "$out/stage1" --tokens coarse \
  --steps 1800 --batch 16 --lr 1e-3 --checkpoint-every 250
# Continue with the optimiser's moments on a longer, lower schedule, paused at 2,100.
[ -e "$out/stage2-cont/state.json" ] || [ -e "$out/stage2-cont/latest" ] || cp -r "$out/stage2" "$out/stage2-cont"
$bin train --data "$train" --out "$out/stage2-cont" --stage 2 --tokens coarse \
  --steps 3600 --until 2100 --batch 16 --lr 5e-4 --checkpoint-every 300
# The paper's tokens: new features, the same texts, fresh moments and warm-up.
$bin train --data "$train" --out "$out/stage2-paper" --stage 2 --init "$out/stage2-cont" --tokens paper \
  --steps 1300 --batch 16 --lr 5e-4 --checkpoint-every 200
# Goal tokens and the grounded "I saw": new texts for the same trajectories, the goal tokens
# cached in OUT. The schedule as it ran: 1,500 steps planned, cut to 1,000 at step 100 and set
# to 1,200 at step 200 (each resume keeps the optimiser's moments).
for plan in "1500 --until 100" "1000 --until 200" "1200"; do
  # shellcheck disable=SC2086
  $bin train --data "$train" --out "$out/goal-grounded" --stage 2 --init "$out/stage2-paper" \
    --goal-tokens --saw grounded --steps $plan --batch 16 --lr 5e-4 --checkpoint-every 100
done
# The goal parser's sentence in every planning prompt (the goal tokens stay).
$bin train --data "$train" --out "$out/goal-parse" --stage 2 --init "$out/goal-grounded" \
  --goal-tokens --goal-parse --saw grounded --steps 1000 --batch 16 --lr 5e-4 \
  --checkpoint-every 100
# The loop's own queries: what the agent loop asks at each step of an expert replay.
$bin train --data "$train" --out "$out/loop" --stage 2 --init "$out/goal-parse" \
  --goal-tokens --goal-parse --saw grounded --loop-steps 6 --steps 800 --batch 16 --lr 5e-4 \
  --checkpoint-every 100
