//! MiniGrid's visibility pass (`Grid.process_vis`) on the 7×7 view as bit rows: which view
//! cells the agent sees, given which cells can be seen behind. The grid world's observation
//! and its explored-cell records run it on every step, so it is branch-free.

/// Side of the square egocentric view (MiniGrid's default `agent_view_size`).
pub const VIEW: usize = 7;

/// MiniGrid's `Grid.process_vis` on bit rows: bit i of `see_behind[j]` says whether view cell
/// (i, j) can be seen behind, bit i of the result's row j whether it is seen. Sight starts at
/// the agent's cell (3, 6) and goes row by row away from the agent; MiniGrid's two loops over a
/// row (towards +i, then towards −i) become two fills through the row's see-behind cells, and
/// each cell that passes sight on also lights the cells ahead of it in the next row. Equal to
/// MiniGrid's loops on every input (`tests::bit_rows_equal_minigrids_loops`).
pub(super) fn process_vis(see_behind: [u8; VIEW]) -> [u8; VIEW] {
    const ALL: u8 = (1 << VIEW) - 1;
    let mut seen = [0u8; VIEW];
    seen[VIEW - 1] = 1 << (VIEW / 2);
    for j in (0..VIEW).rev() {
        // MiniGrid's first loop: i in 0..VIEW − 1 passes sight to i + 1.
        let up_passers = see_behind[j] & (ALL >> 1);
        let after_up = fill_up(seen[j], up_passers);
        let passed_up = after_up & up_passers;
        // Its second loop, from what the first left: i in 1..VIEW passes sight to i − 1.
        let down_passers = see_behind[j] & (ALL << 1) & ALL;
        let after_down = fill_down(after_up, down_passers);
        let passed_down = after_down & down_passers;
        seen[j] = after_down;
        if j > 0 {
            seen[j - 1] |= passed_up | passed_up << 1 | passed_down | passed_down >> 1;
        }
    }
    seen
}

/// What `seen` reaches towards higher bits through `passers` (bit i hands sight on to bit
/// i + 1), in three doubling steps (Kogge–Stone): after the step of shift k, all within 2k − 1
/// hops is reached, and a row has at most VIEW − 1 = 6 hops.
#[inline]
fn fill_up(mut seen: u8, mut passers: u8) -> u8 {
    for k in [1, 2, 4] {
        seen |= (seen & passers) << k;
        // Bit i now passes 2k cells when it and bit i + k each pass k.
        passers &= passers >> k;
    }
    seen
}

/// [`fill_up`] towards lower bits: bit i of `passers` hands sight on to bit i − 1.
#[inline]
fn fill_down(mut seen: u8, mut passers: u8) -> u8 {
    for k in [1, 2, 4] {
        seen |= (seen & passers) >> k;
        passers &= passers << k;
    }
    seen
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// MiniGrid's `Grid.process_vis` loops as written there, on a view's see-behind flags.
    pub(in crate::env) fn minigrid_process_vis(
        see_behind: [[bool; VIEW]; VIEW],
    ) -> [[bool; VIEW]; VIEW] {
        let mut mask = [[false; VIEW]; VIEW];
        mask[VIEW / 2][VIEW - 1] = true;
        for j in (0..VIEW).rev() {
            for i in 0..VIEW - 1 {
                if !mask[i][j] || !see_behind[i][j] {
                    continue;
                }
                mask[i + 1][j] = true;
                if j > 0 {
                    mask[i + 1][j - 1] = true;
                    mask[i][j - 1] = true;
                }
            }
            for i in (1..VIEW).rev() {
                if !mask[i][j] || !see_behind[i][j] {
                    continue;
                }
                mask[i - 1][j] = true;
                if j > 0 {
                    mask[i - 1][j - 1] = true;
                    mask[i][j - 1] = true;
                }
            }
        }
        mask
    }

    #[test]
    fn bit_rows_equal_minigrids_loops() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // Every density of blockers, from none to all; 2^49 views are too many to list.
        for case in 0..200_000 {
            let open = (case % 11) as f64 / 10.0;
            let flags: [[bool; VIEW]; VIEW] =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.random_bool(open)));
            let mut bits = [0u8; VIEW];
            for (i, column) in flags.iter().enumerate() {
                for (j, &f) in column.iter().enumerate() {
                    bits[j] |= u8::from(f) << i;
                }
            }
            let seen = process_vis(bits);
            let expected = minigrid_process_vis(flags);
            for (i, column) in expected.iter().enumerate() {
                for (j, &e) in column.iter().enumerate() {
                    assert_eq!(seen[j] >> i & 1 == 1, e, "cell ({i}, {j}) of {flags:?}");
                }
            }
            assert_eq!(seen.iter().fold(0, |a, r| a | r) >> VIEW, 0);
        }
    }
}
