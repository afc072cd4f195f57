#!/usr/bin/env bash
# Regenerates tests/fixtures/store/ from the code of commit f07b41b (the records as
# `service::records` serialised them, before the store's frozen types): exports that commit
# into a temp directory, adds generate.rs as an example there and runs it.
# Usage: scripts/store_fixtures/run.sh   (honours CARGO_TARGET_DIR)
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
commit=f07b41b
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
git -C "$repo" archive "$commit" | tar -x -C "$tmp"
mkdir -p "$tmp/examples"
cp "$repo/scripts/store_fixtures/generate.rs" "$tmp/examples/store_fixtures.rs"
(cd "$tmp" && cargo run --quiet --example store_fixtures -- "$repo/tests/fixtures/store")
