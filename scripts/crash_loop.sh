#!/usr/bin/env bash
# Crash durability, the long version (issue 13, "Trust"): `firl serve` killed with SIGKILL at
# seeded random moments while concurrent clients write, restarted on the same data directory,
# every acknowledged write checked and `firl admin verify` run after each kill. Prints cycles,
# acknowledged writes, lost, corrupt; fails unless 0 lost and 0 corrupt.
#
#   scripts/crash_loop.sh [CYCLES [SEED]]     (default 100 cycles, seed 1)
set -euo pipefail
cd "$(dirname "$0")/.."
export FIRL_CRASH_CYCLES="${1:-100}" FIRL_CRASH_SEED="${2:-1}"
exec cargo test --test firl crash::acknowledged_writes_survive_sigkill_long -- --ignored --nocapture
