#!/usr/bin/env bash
# Trains the unseen-cell skill pool in skills/unseen/ from the committed door-memory skills in
# skills/memory/ (fixed seeds, two at a time, one per core), in two stages of 2M env steps:
#   1. widened from skills/memory/<colour> with the unseen-cell counts (--unseen-cells: their
#      weights start at zero, so each skill starts as its door-memory version); 32 envs,
#      learning rate 3e-4                                                -> OUT_DIR/u1/<colour>/
#   2. continuing from 1 with 64 envs (8,192 steps per update), learning rate 1.5e-4
#                                                                         -> OUT_DIR/<colour>/
# All stages: half of the training episodes start after the views from 1 to 4 random poses
# (--prior-views 0.5: cells explored and doors remembered, as on a later stage of a multi-door
# task), 70% are redrawn until the door is out of view (--hidden-starts 0.7); discount 0.95 (a
# detour costs 5% of the return per step, against 1% at 0.99), revisit penalty 0.1, entropy
# 0.003, critic warm-up 10, final weights (--keep-last).
# A stage whose package already exists is skipped. Learning curves: OUT_DIR/u1/<colour>.log,
# OUT_DIR/<colour>.log.
# Usage: scripts/train_unseen_skills.sh [OUT_DIR]   (default: skills/unseen)
# FIRL=path/to/firl uses that binary instead of building one (the committed pool was trained
# with a copy of the release binary, so that rebuilding meanwhile could not change it).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills/unseen}"
. scripts/pool_lib.sh
mkdir -p "$out/u1"
common=(--hidden 64,64 --cell-embed 20 --eval-episodes 1000 --revisit-penalty 0.1
  --critic-warmup 10 --entropy-coef 0.003 --gamma 0.95 --door-memory --unseen-cells
  --prior-views 0.5 --hidden-starts 0.7 --keep-last --steps 2000000)
# stage <colour> <seed> <init package> <out package> <envs> <learning rate>
stage() {
  local color=$1 seed=$2 init=$3 dest=$4 envs=$5 lr=$6
  if [ ! -f "$dest/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$seed" "${common[@]}" --envs "$envs" \
      --lr "$lr" --init "$init" --out "$dest" > "$dest.log" 2>&1
  fi
}
train() {
  local color=$1 seed=$2
  stage "$color" "$((50 + seed))" "skills/memory/$color" "$out/u1/$color" 32 3e-4
  stage "$color" "$((60 + seed))" "$out/u1/$color" "$out/$color" 64 1.5e-4
  tail -n 1 "$out/$color.log"
}
train_pool
