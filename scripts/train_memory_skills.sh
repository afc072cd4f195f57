#!/usr/bin/env bash
# Trains the door-memory skill pool in skills/memory/ from the committed memoryless skills in
# skills/ (fixed seeds, two at a time, one per core), in two stages:
#   1. 1M env steps, widened from skills/<colour> (--door-memory: the memory's weights start at
#      zero, so the skill starts as the memoryless one); half of the training episodes start
#      with each door already seen (--prior-sightings 0.5), half are redrawn until the door is
#      out of view (--hidden-starts 0.5); best validation checkpoint       -> OUT_DIR/m1/<colour>/
#   2. 2M env steps continuing from 1 with both shares at 0.7, final weights (--keep-last: the
#      validation episodes start without prior sightings, so they cannot tell how well a
#      checkpoint uses the memory)                                       -> OUT_DIR/<colour>/
# Both stages: learning rate 3e-4, revisit penalty 0.1, entropy 0.003, critic warm-up 10.
# A stage whose package already exists is skipped. Learning curves: OUT_DIR/m1/<colour>.log,
# OUT_DIR/<colour>.log.
# Usage: scripts/train_memory_skills.sh [OUT_DIR]   (default: skills/memory)
# FIRL=path/to/firl uses that binary instead of building one (see scripts/pool_lib.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills/memory}"
. scripts/pool_lib.sh
mkdir -p "$out/m1"
common=(--envs 32 --hidden 64,64 --cell-embed 20 --eval-episodes 1000 --lr 3e-4
  --revisit-penalty 0.1 --critic-warmup 10 --entropy-coef 0.003 --door-memory)
train() {
  local color=$1 seed=$2
  if [ ! -f "$out/m1/$color/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$seed" "${common[@]}" --steps 1000000 \
      --prior-sightings 0.5 --hidden-starts 0.5 --init "skills/$color" --out "$out/m1/$color" \
      > "$out/m1/$color.log" 2>&1
  fi
  if [ ! -f "$out/$color/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$((seed + 10))" "${common[@]}" --steps 2000000 \
      --prior-sightings 0.7 --hidden-starts 0.7 --keep-last --init "$out/m1/$color" --out "$out/$color" \
      > "$out/$color.log" 2>&1
  fi
  tail -n 1 "$out/$color.log"
}
train_pool
