# Sourced by the skill-pool training scripts (run from the repository root).
# The binary: $FIRL if set (e.g. a copy of the release binary, so that rebuilding meanwhile
# cannot change a long training run), else a fresh release build.
firl="${FIRL:-./target/release/firl}"
[ -n "${FIRL:-}" ] || cargo build --release --quiet

# Calls the script's `train <colour> <n>` for the six colours of the pool (n = 1..6, the
# colour's place in it, from which each script derives its seeds), two at a time, one per core.
train_pool() {
  local pairs=("red 1" "green 2" "blue 3" "purple 4" "yellow 5" "grey 6")
  for ((k = 0; k < ${#pairs[@]}; k += 2)); do
    train ${pairs[k]} &
    train ${pairs[k + 1]} &
    wait
  done
}
