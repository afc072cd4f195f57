//! Dead reckoning: the agent's record (door memory and unseen-cell counts, `env::memory`)
//! rebuilt from what a MiniGrid client can send — the 147 image values of each step — and
//! the actions taken, without the agent's position or heading.
//!
//! Positions are kept in the episode's own frame: the agent starts at (0, 0) facing +x, a
//! turn changes the heading, and `forward` moves one cell exactly when the cell ahead in the
//! last image could be entered (MiniGrid's `can_overlap`: empty, floor, goal, lava or an open
//! door). The door memory only needs offsets from the agent, so it is exact.
//!
//! The unseen-cell counts need the room's interior, which an image does not place. The grid
//! side is given; the interior is the square of side `size - 2` that contains every non-wall
//! cell seen and no wall cell seen (MiniGrid shows cells beyond the grid as walls too). Rooms
//! without inner walls (firl's door tasks) place it exactly once the agent has seen a wall on
//! each axis; until then several squares fit, and the counts are their mean, rounded. An inner
//! wall can rule out every square: walls are then ignored and only the seen floor constrains
//! the square. docs/sessions.md gives the measured agreement with the true counts.

use super::grid::{DIR_TO_VEC, OBS_LEN, VIEW};
use super::memory::{MEMORY_LEN, MEMORY_PER_COLOR, UNSEEN_LEN, sector};
use serde::{Deserialize, Serialize};

/// Grid sides a session accepts: MiniGrid's smallest room up to offsets the door memory carries.
pub const GRID_SIZES: std::ops::RangeInclusive<usize> = 3..=32;
/// The grid side when a client names none: firl's door tasks (a 7×7 room).
pub const DEFAULT_GRID_SIZE: usize = 9;

const WALL: u8 = 2;
const DOOR: u8 = 4;
/// The view cell straight ahead of the agent (column 3, row 5).
const AHEAD_CELL: usize = (3 * VIEW + 5) * 3;
const REACH: i32 = (VIEW - 1) as i32;
const HALF: i32 = (VIEW / 2) as i32;

/// MiniGrid's `can_overlap` by encoded object type (and door state).
fn enterable(kind: u8, state: u8) -> bool {
    matches!(kind, 1 | 3 | 8 | 9) || (kind == DOOR && state == 0)
}

/// The agent's record, rebuilt step by step. Feed it `observe` after the reset and after
/// every step, and `act` with each action taken in between.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DeadReckoning {
    size: usize,
    /// The agent's cell and heading in the episode's frame.
    x: i32,
    y: i32,
    dir: u8,
    /// The cell ahead in the last image (type, state), which decides whether `forward` moves.
    ahead: Option<(u8, u8)>,
    /// Per colour: where its door was last seen, and whether it was open.
    doors: [Option<(i32, i32, bool)>; 6],
    /// Bit rows over the window of cells the agent can see (see [`Self::origin`]).
    seen: Vec<u128>,
    walls: Vec<u128>,
    /// Bounds of the non-wall cells seen: (min x, max x, min y, max y).
    floor: Option<(i32, i32, i32, i32)>,
}

/// Why a step cannot be reckoned: the client's stream does not fit the grid it named.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ReckoningError {
    #[error("grid_size {0} is outside {min}..={max}", min = GRID_SIZES.start(), max = GRID_SIZES.end())]
    GridSize(usize),
    #[error(
        "the agent's reckoned position left a {0}x{0} grid: is grid_size that of the environment, and were the returned actions the ones executed?"
    )]
    LeftGrid(usize),
    #[error("{0}")]
    Image(String),
}

impl DeadReckoning {
    /// Nothing seen yet, in a grid of side `size` (walls included).
    pub fn new(size: usize) -> Result<DeadReckoning, ReckoningError> {
        if !GRID_SIZES.contains(&size) {
            return Err(ReckoningError::GridSize(size));
        }
        let side = Self::side_of(size);
        Ok(DeadReckoning {
            size,
            x: 0,
            y: 0,
            dir: 0,
            ahead: None,
            doors: [None; 6],
            seen: vec![0; side],
            walls: vec![0; side],
            floor: None,
        })
    }

    pub fn grid_size(&self) -> usize {
        self.size
    }

    /// Side of the window: the agent stays within `size - 3` cells of its start on each axis
    /// and sees up to six cells further.
    fn side_of(size: usize) -> usize {
        2 * (size - 3 + REACH as usize) + 1
    }

    /// Window coordinate of the episode frame's (0, 0).
    fn origin(&self) -> i32 {
        (self.seen.len() / 2) as i32
    }

    fn in_window(&self, x: i32, y: i32) -> Option<(usize, usize)> {
        let (wx, wy) = (x + self.origin(), y + self.origin());
        let side = self.seen.len() as i32;
        ((0..side).contains(&wx) && (0..side).contains(&wy)).then_some((wx as usize, wy as usize))
    }

    fn bit(rows: &[u128], (wx, wy): (usize, usize)) -> bool {
        rows[wy] >> wx & 1 == 1
    }

    /// The cell at view column `i`, row `j` in the episode's frame.
    fn view_cell(&self, i: usize, j: usize) -> (i32, i32) {
        let (ahead, right) = (REACH - j as i32, i as i32 - HALF);
        let (fx, fy) = DIR_TO_VEC[self.dir as usize];
        let (rx, ry) = DIR_TO_VEC[(self.dir as usize + 1) % 4];
        (
            self.x + ahead * fx + right * rx,
            self.y + ahead * fy + right * ry,
        )
    }

    /// The action taken after the last observation (MiniGrid's indices: 0 left, 1 right,
    /// 2 forward; the others do not move the agent).
    pub fn act(&mut self, action: u32) -> Result<(), ReckoningError> {
        match action {
            0 => self.dir = (self.dir + 3) % 4,
            1 => self.dir = (self.dir + 1) % 4,
            2 if self
                .ahead
                .is_some_and(|(kind, state)| enterable(kind, state)) =>
            {
                let (fx, fy) = DIR_TO_VEC[self.dir as usize];
                let reach = (self.size - 3) as i32;
                let (x, y) = (self.x + fx, self.y + fy);
                if x.abs() > reach || y.abs() > reach {
                    return Err(ReckoningError::LeftGrid(self.size));
                }
                (self.x, self.y) = (x, y);
            }
            _ => {}
        }
        Ok(())
    }

    /// Records what `image` (MiniGrid's 7×7×3 view in C order) shows from the current pose.
    pub fn observe(&mut self, image: &[u8; OBS_LEN]) -> Result<(), ReckoningError> {
        for i in 0..VIEW {
            for j in 0..VIEW {
                let at = (i * VIEW + j) * 3;
                let (kind, colour, state) = (image[at], image[at + 1], image[at + 2]);
                if kind == 0 {
                    continue;
                }
                let (x, y) = self.view_cell(i, j);
                let w = self
                    .in_window(x, y)
                    .ok_or(ReckoningError::LeftGrid(self.size))?;
                self.seen[w.1] |= 1 << w.0;
                if kind == WALL {
                    self.walls[w.1] |= 1 << w.0;
                    continue;
                }
                self.floor = Some(match self.floor {
                    None => (x, x, y, y),
                    Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
                });
                let own_cell = (i, j) == (HALF as usize, REACH as usize);
                if kind == DOOR && !own_cell {
                    let slot = self.doors.get_mut(colour as usize).ok_or_else(|| {
                        ReckoningError::Image(format!(
                            "[{}]: door colour {colour} is not a MiniGrid colour (0..=5)",
                            at + 1
                        ))
                    })?;
                    *slot = Some((x, y, state == 0));
                }
            }
        }
        self.ahead = Some((image[AHEAD_CELL], image[AHEAD_CELL + 2]));
        Ok(())
    }

    /// (ahead, right) of an episode-frame cell from the agent.
    fn egocentric(&self, x: i32, y: i32) -> (i32, i32) {
        let (fx, fy) = DIR_TO_VEC[self.dir as usize];
        let (rx, ry) = DIR_TO_VEC[(self.dir as usize + 1) % 4];
        let (dx, dy) = (x - self.x, y - self.y);
        (dx * fx + dy * fy, dx * rx + dy * ry)
    }

    /// The 24 raw door-memory values, as `DoorMemory::raw` gives them.
    pub fn door_memory(&self) -> [i32; MEMORY_LEN] {
        let mut out = [0; MEMORY_LEN];
        for (k, door) in self.doors.iter().enumerate() {
            if let Some((x, y, open)) = *door {
                let (ahead, right) = self.egocentric(x, y);
                out[k * MEMORY_PER_COLOR..(k + 1) * MEMORY_PER_COLOR].copy_from_slice(&[
                    1,
                    open as i32,
                    ahead,
                    right,
                ]);
            }
        }
        out
    }

    /// Where the interior's lowest corner may lie: every square of side `size - 2` holding
    /// all the floor seen and, if any does, no wall seen.
    pub fn interior_candidates(&self) -> Vec<(i32, i32)> {
        let n = (self.size - 2) as i32;
        let Some((x0, x1, y0, y1)) = self.floor else {
            return Vec::new();
        };
        let mut all = Vec::new();
        for b in y1 - n + 1..=y0 {
            for a in x1 - n + 1..=x0 {
                all.push((a, b));
            }
        }
        let clear: Vec<(i32, i32)> = all
            .iter()
            .copied()
            .filter(|&(a, b)| !self.any_wall_in(a, b, n))
            .collect();
        if clear.is_empty() { all } else { clear }
    }

    fn any_wall_in(&self, a: i32, b: i32, n: i32) -> bool {
        (b..b + n).any(|y| {
            (a..a + n).any(|x| {
                self.in_window(x, y)
                    .is_some_and(|w| Self::bit(&self.walls, w))
            })
        })
    }

    /// The 4 raw unseen-cell counts (ahead, right, behind, left), as
    /// `ExploredCells::unseen_sectors` gives them when the interior is placed; the rounded
    /// mean over the places still possible otherwise.
    pub fn unseen_cells(&self) -> [i32; UNSEEN_LEN] {
        let n = (self.size - 2) as i32;
        let candidates = self.interior_candidates();
        if candidates.is_empty() {
            return [0; UNSEEN_LEN];
        }
        let mut sums = [0i64; UNSEEN_LEN];
        for &(a, b) in &candidates {
            for y in b..b + n {
                for x in a..a + n {
                    let seen = self
                        .in_window(x, y)
                        .is_some_and(|w| Self::bit(&self.seen, w));
                    if !seen {
                        sums[sector(self.egocentric(x, y))] += 1;
                    }
                }
            }
        }
        let k = candidates.len() as i64;
        sums.map(|s| ((2 * s + k) / (2 * k)) as i32)
    }

    /// Checks a record a client sent back (unary Act's `session_state`): shapes and bounds.
    pub fn validate(&self) -> Result<(), String> {
        if !GRID_SIZES.contains(&self.size) {
            return Err(format!("grid size {} outside {GRID_SIZES:?}", self.size));
        }
        let side = Self::side_of(self.size);
        if self.seen.len() != side || self.walls.len() != side {
            return Err(format!(
                "bit rows: {} and {}, expected {side}",
                self.seen.len(),
                self.walls.len()
            ));
        }
        let mask = if side == 128 {
            u128::MAX
        } else {
            (1u128 << side) - 1
        };
        if self.seen.iter().chain(&self.walls).any(|r| r & !mask != 0) {
            return Err("bit rows reach past the window".into());
        }
        let reach = (self.size - 3) as i32;
        if self.x.abs() > reach || self.y.abs() > reach || self.dir > 3 {
            return Err("the agent's pose is outside the grid".into());
        }
        let inside = |x: i32, y: i32| self.in_window(x, y).is_some();
        if self.doors.iter().flatten().any(|&(x, y, _)| !inside(x, y)) {
            return Err("a remembered door is outside the window".into());
        }
        if let Some((x0, x1, y0, y1)) = self.floor
            && (x0 > x1 || y0 > y1 || !inside(x0, y0) || !inside(x1, y1))
        {
            return Err("the floor bounds are outside the window".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::TaskSpec;
    use crate::env::grid::Action;
    use crate::env::memory::MemoryInputs;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random episodes of the 3-door task: the reckoned door memory equals the episode's at
    /// every step, and the reckoned counts equal the true ones once the interior is placed.
    #[test]
    fn reckoning_matches_the_episode_record() {
        let spec = TaskSpec::open_doors(vec![
            crate::env::Color::Red,
            crate::env::Color::Green,
            crate::env::Color::Blue,
        ]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut steps, mut placed, mut counts_equal) = (0, 0, 0);
        for seed in 0..200 {
            let mut episode = spec.generate(seed);
            let mut reckoning = DeadReckoning::new(spec.size).unwrap();
            loop {
                reckoning.observe(&episode.observe()).unwrap();
                let raw = MemoryInputs::DoorsAndUnseen.raw(&episode);
                assert_eq!(
                    reckoning.door_memory().as_slice(),
                    &raw[..MEMORY_LEN],
                    "seed {seed}"
                );
                steps += 1;
                if reckoning.interior_candidates().len() == 1 {
                    placed += 1;
                    assert_eq!(
                        reckoning.unseen_cells().as_slice(),
                        &raw[MEMORY_LEN..],
                        "seed {seed}"
                    );
                }
                counts_equal +=
                    (reckoning.unseen_cells().as_slice() == &raw[MEMORY_LEN..]) as usize;
                let action = [
                    Action::Left,
                    Action::Right,
                    Action::Forward,
                    Action::Forward,
                    Action::Toggle,
                ][rng.random_range(0..5)];
                reckoning.act(action as u32).unwrap();
                if episode.step(action).done() {
                    break;
                }
            }
        }
        println!("interior placed on {placed} of {steps} steps; counts exact on {counts_equal}");
        assert!(
            placed * 10 > steps * 8,
            "interior placed on {placed} of {steps} steps"
        );
        assert!(counts_equal >= placed);
    }

    #[test]
    fn bad_grid_sizes_and_colours_are_refused() {
        assert_eq!(DeadReckoning::new(2), Err(ReckoningError::GridSize(2)));
        let mut r = DeadReckoning::new(9).unwrap();
        let mut image = [0u8; OBS_LEN];
        image[0] = DOOR;
        image[1] = 9;
        assert!(
            matches!(r.observe(&image), Err(ReckoningError::Image(m)) if m.starts_with("[1]: "))
        );
    }

    #[test]
    fn walking_out_of_the_named_grid_is_an_error() {
        let mut r = DeadReckoning::new(5).unwrap();
        let mut open = [0u8; OBS_LEN];
        for c in open.chunks_mut(3) {
            c[0] = 1;
        }
        let mut result = Ok(());
        for _ in 0..4 {
            r.observe(&open).unwrap();
            result = r.act(2);
            if result.is_err() {
                break;
            }
        }
        assert_eq!(result, Err(ReckoningError::LeftGrid(5)));
    }
}
