#!/usr/bin/env bash
# Retrains the six committed colour skills in skills/ reproducibly (fixed seeds), two at a
# time (one per core). Usage: scripts/train_skills.sh [OUT_DIR]   (default: skills)
# Each run prints its learning curve to OUT_DIR/<colour>.log and writes OUT_DIR/<colour>/.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills}"
steps="${FIRL_SKILL_STEPS:-3000000}"
cargo build --release --quiet
mkdir -p "$out"
train() {
  local color=$1 seed=$2
  ./target/release/firl train-skill --color "$color" --seed "$seed" --steps "$steps" \
    --lr 1e-3 --envs 32 --hidden 64,64 --cell-embed 20 --eval-episodes 1000 \
    --out "$out/$color" > "$out/$color.log" 2>&1
  tail -n 1 "$out/$color.log"
}
pairs=("red 1" "green 2" "blue 3" "purple 4" "yellow 5" "grey 6")
for ((k = 0; k < ${#pairs[@]}; k += 2)); do
  train ${pairs[k]} &
  train ${pairs[k + 1]} &
  wait
done
