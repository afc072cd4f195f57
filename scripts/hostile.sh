#!/usr/bin/env bash
# Issue 20's hostile-client and corruption suites at larger counts than the CI run:
# FIRL_HOSTILE_SCALE multiplies the ping-flooding sockets (200 each), the made-up method
# names (300 each), the rapid resets (2,000), the CONTINUATION floods (20) and the good
# client's Acts under abuse (300); the float-field and oversized-field suites and the
# corruption suite (a byte flipped at every 1% of the database) run whole either way.
# Usage: scripts/hostile.sh [SCALE]   (default 2; each socket takes two file descriptors, so
# keep 400 * SCALE under `ulimit -n`)
set -euo pipefail
cd "$(dirname "$0")/.."
export FIRL_HOSTILE_SCALE="${1:-2}"
cargo test --test firl -- hostile:: hostile_load:: float_fields:: corruption:: \
  session_state_is_authenticated --nocapture
