#!/usr/bin/env bash
# Prints the skill table of docs/skill-pools.md from skills/<colour>/skill.json and curve.csv: final greedy
# success (1,000 fresh episodes), env steps and wall time of all training behind the package
# (a run continued with --init adds the steps of the package it started from), and the first
# periodic greedy evaluation (500 validation episodes) of the last run at or above 98%, counted
# from the very start of training.
set -euo pipefail
dir="${1:-skills}"
python3 - "$dir" <<'PY'
import csv, json, os, sys
d = sys.argv[1]
print("| skill | greedy success (1,000 eps) | mean return | mean length | env steps (all stages) | wall s | first val ≥ 98% (steps, s) |")
print("|---|---|---|---|---|---|---|")
for c in ["red", "green", "blue", "purple", "yellow", "grey"]:
    path = os.path.join(d, c, "skill.json")
    if not os.path.exists(path):
        continue
    meta = json.load(open(path))
    t, e = meta["training"], meta["eval"]
    init = t.get("init") or {"env_steps": 0, "wall_seconds": 0.0}
    steps, secs = init["env_steps"] + t["env_steps"], init["wall_seconds"] + t["wall_seconds"]
    first = "not reached"
    for row in csv.DictReader(open(os.path.join(d, c, "curve.csv"))):
        if row["greedy_success"] and float(row["greedy_success"]) >= 0.98:
            first = "%d, %.0f" % (init["env_steps"] + int(row["env_steps"]),
                                  init["wall_seconds"] + float(row["wall_seconds"]))
            break
    print("| %s | %.1f%% | %.3f | %.2f | %d | %.0f | %s |" % (
        meta["name"], 100 * e["success_rate"], e["mean_return"], e["mean_length"], steps, secs, first))
PY
