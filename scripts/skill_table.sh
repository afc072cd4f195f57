#!/usr/bin/env bash
# Prints the README's skill table from skills/<colour>/skill.json and curve.csv:
# final greedy success (1,000 fresh episodes), env steps and wall time of the run, and the
# first periodic greedy evaluation (500 validation episodes) at or above 98%.
set -euo pipefail
dir="${1:-skills}"
printf '| skill | greedy success (1,000 eps) | mean return | mean length | env steps | wall s | steps/s | first val ≥ 98%% (steps, s) |\n|---|---|---|---|---|---|---|---|\n'
for c in red green blue purple yellow grey; do
  m="$dir/$c/skill.json"
  [ -f "$m" ] || continue
  num() { grep -o "\"$1\": *[0-9.e+-]*" "$m" | head -n 1 | sed 's/.*: *//'; }
  success=$(num success_rate); ret=$(num mean_return); len=$(num mean_length)
  steps=$(num env_steps); wall=$(num wall_seconds)
  first=$(awk -F, 'NR > 1 && $9 != "" && $9 >= 0.98 { printf "%d, %.0f", $1, $2; exit }' "$dir/$c/curve.csv")
  awk -v c="$c" -v s="$success" -v r="$ret" -v l="$len" -v n="$steps" -v w="$wall" -v f="${first:-not reached}" \
    'BEGIN { printf "| open-%s | %.1f%% | %.3f | %.2f | %d | %.0f | %.0f | %s |\n", c, 100 * s, r, l, n, w, n / w, f }'
done
