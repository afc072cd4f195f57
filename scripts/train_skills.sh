#!/usr/bin/env bash
# Retrains the six committed colour skills in skills/ reproducibly (fixed seeds), two at a
# time (one per core), in two stages:
#   1. 3M env steps from fresh weights with the easy-first curriculum  -> OUT_DIR/base/<colour>/
#   2. 1M env steps continuing from stage 1 with the revisit penalty  -> OUT_DIR/<colour>/
#      (a step back into a state already visited in the episode costs 0.1: a greedy
#      memoryless policy that revisits a state loops until the time limit).
# Stage 1 is skipped for a colour whose OUT_DIR/base/<colour>/skill.json exists, so stage 2
# can be rerun alone from kept base packages.
# Usage: scripts/train_skills.sh [OUT_DIR]   (default: skills)
# Each run prints its learning curve to OUT_DIR/<colour>.log (stage 1: OUT_DIR/base/<colour>.log).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills}"
base_steps="${FIRL_SKILL_STEPS:-3000000}"
tune_steps="${FIRL_SKILL_TUNE_STEPS:-1000000}"
cargo build --release --quiet
mkdir -p "$out/base"
common=(--envs 32 --hidden 64,64 --cell-embed 20 --eval-episodes 1000)
train() {
  local color=$1 seed=$2
  if [ ! -f "$out/base/$color/skill.json" ]; then
    ./target/release/firl train-skill --color "$color" --seed "$seed" --steps "$base_steps" \
      --lr 1e-3 "${common[@]}" --out "$out/base/$color" > "$out/base/$color.log" 2>&1
  fi
  ./target/release/firl train-skill --color "$color" --seed "$seed" --steps "$tune_steps" \
    --lr 3e-4 "${common[@]}" --revisit-penalty 0.1 --init "$out/base/$color" --critic-warmup 10 \
    --out "$out/$color" > "$out/$color.log" 2>&1
  tail -n 1 "$out/$color.log"
}
pairs=("red 1" "green 2" "blue 3" "purple 4" "yellow 5" "grey 6")
for ((k = 0; k < ${#pairs[@]}; k += 2)); do
  train ${pairs[k]} &
  train ${pairs[k + 1]} &
  wait
done
