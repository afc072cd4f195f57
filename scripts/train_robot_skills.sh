#!/usr/bin/env bash
# Retrains the six buttons-world skills ("press the <colour> button": PressOne(colour) among 2–4
# other buttons, 0–2 interior walls) reproducibly with Gaussian PPO (fixed seeds 1..6), two at a
# time (one per core), into OUT_DIR/<colour>/ (a firl skill package plus robot.json with the
# training record and the greedy evaluation on 1000 held-out episodes), learning curves in
# OUT_DIR/<colour>.log.
# Usage: scripts/train_robot_skills.sh [OUT_DIR]   (default: skills/robot)
# FIRL=path/to/firl uses that binary instead of building one (see scripts/pool_lib.sh);
# FIRL_ROBOT_STEPS overrides the env steps per skill.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-skills/robot}"
steps="${FIRL_ROBOT_STEPS:-2000000}"
. scripts/pool_lib.sh
mkdir -p "$out"
train() {
  local color=$1 seed=$2
  "$firl" train-skill --world buttons --color "$color" --seed "$seed" --steps "$steps" \
    --init-log-std=-1.0 --eval-every 200000 --val-episodes 200 --eval-episodes 1000 \
    --out "$out/$color" > "$out/$color.log" 2>&1
  tail -n 1 "$out/$color.log"
}
train_pool
