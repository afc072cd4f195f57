#!/usr/bin/env bash
# Retrains the six committed colour skills in skills/ reproducibly (fixed seeds), two at a
# time (one per core), in three stages:
#   1. 3M env steps from fresh weights with the easy-first curriculum    -> OUT_DIR/base/<colour>/
#   2. 1M env steps continuing from 1 with the revisit penalty            -> OUT_DIR/tune1/<colour>/
#   3. 1M env steps continuing from 2, entropy bonus 0.003 instead of 0.01 -> OUT_DIR/<colour>/
# The revisit penalty (0.1) is charged for every step back into a state already visited in the
# episode: a greedy memoryless policy that revisits a state loops until the time limit.
# A stage whose package already exists (OUT_DIR/<stage>/<colour>/skill.json) is skipped, so the
# later stages can be rerun alone from kept earlier ones.
# Usage: scripts/train_skills.sh [OUT_DIR]   (default: skills)
# FIRL=path/to/firl uses that binary instead of building one (see scripts/pool_lib.sh).
# Learning curves go to OUT_DIR/<stage>/<colour>.log (the last stage: OUT_DIR/<colour>.log).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills}"
base_steps="${FIRL_SKILL_STEPS:-3000000}"
tune_steps="${FIRL_SKILL_TUNE_STEPS:-1000000}"
. scripts/pool_lib.sh
mkdir -p "$out/base" "$out/tune1"
common=(--envs 32 --hidden 64,64 --cell-embed 20 --eval-episodes 1000)
tune=(--steps "$tune_steps" --lr 3e-4 --revisit-penalty 0.1 --critic-warmup 10)
train() {
  local color=$1 seed=$2
  if [ ! -f "$out/base/$color/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$seed" --steps "$base_steps" \
      --lr 1e-3 "${common[@]}" --out "$out/base/$color" > "$out/base/$color.log" 2>&1
  fi
  if [ ! -f "$out/tune1/$color/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$seed" "${common[@]}" "${tune[@]}" \
      --init "$out/base/$color" --out "$out/tune1/$color" > "$out/tune1/$color.log" 2>&1
  fi
  "$firl" train-skill --color "$color" --seed "$seed" "${common[@]}" "${tune[@]}" \
    --entropy-coef 0.003 --init "$out/tune1/$color" --out "$out/$color" > "$out/$color.log" 2>&1
  tail -n 1 "$out/$color.log"
}
train_pool
