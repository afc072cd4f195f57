#!/usr/bin/env bash
# Trains the unseen-cell skill pool in skills/unseen/ from the committed door-memory skills in
# skills/memory/ (fixed seeds, two at a time, one per core): 2M env steps each, widened with
# the unseen-cell counts (--unseen-cells: their weights start at zero, so each skill starts as
# its door-memory version); half of the training episodes start after the views from 1 to 4
# random poses (--prior-views 0.5: cells explored and doors remembered, as on a later stage
# of a multi-door task), 70% are redrawn until the door is out of view (--hidden-starts 0.7);
# discount 0.95 (a detour costs 5% of the return per step, against 1% at 0.99), learning
# rate 3e-4, revisit penalty 0.1, entropy 0.003, critic warm-up 10, final weights.
# A skill whose package already exists is skipped. Learning curves: OUT_DIR/<colour>.log.
# Usage: scripts/train_unseen_skills.sh [OUT_DIR]   (default: skills/unseen)
# FIRL=path/to/firl uses that binary instead of building one (the committed pool was trained
# with a copy of the release binary, so that rebuilding meanwhile could not change it).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills/unseen}"
firl="${FIRL:-./target/release/firl}"
[ -n "${FIRL:-}" ] || cargo build --release --quiet
mkdir -p "$out"
common=(--envs 32 --hidden 64,64 --cell-embed 20 --eval-episodes 1000 --lr 3e-4
  --revisit-penalty 0.1 --critic-warmup 10 --entropy-coef 0.003 --gamma 0.95 --door-memory
  --unseen-cells --prior-views 0.5 --hidden-starts 0.7 --keep-last --steps 2000000)
train() {
  local color=$1 seed=$2
  if [ ! -f "$out/$color/skill.json" ]; then
    "$firl" train-skill --color "$color" --seed "$seed" "${common[@]}" \
      --init "skills/memory/$color" --out "$out/$color" > "$out/$color.log" 2>&1
  fi
  tail -n 1 "$out/$color.log"
}
pairs=("red 51" "green 52" "blue 53" "purple 54" "yellow 55" "grey 56")
for ((k = 0; k < ${#pairs[@]}; k += 2)); do
  train ${pairs[k]} &
  train ${pairs[k + 1]} &
  wait
done
