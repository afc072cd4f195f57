#!/usr/bin/env bash
# Issue 20's hostile-client and corruption suites at larger counts than the CI run:
# FIRL_HOSTILE_SCALE multiplies the ping-flooding sockets (200 each) and the made-up method
# names (300 each); the corruption suite flips a byte at every 1% of the database either way.
# Usage: scripts/hostile.sh [SCALE]   (default 2; each socket takes two file descriptors, so
# keep 400 * SCALE under `ulimit -n`)
set -euo pipefail
cd "$(dirname "$0")/.."
export FIRL_HOSTILE_SCALE="${1:-2}"
cargo test --test firl -- hostile:: corruption:: session_state_is_authenticated --nocapture
