//! The grid world: MiniGrid 3.x objects, dynamics and the egocentric observation.
//!
//! Indices, door states, action effects and the 7×7×3 view (rotation, out-of-grid walls,
//! `process_vis` occlusion, the carried object at the agent's cell) follow Farama Minigrid
//! exactly; `tests/it/golden.rs` replays observations recorded from the real package. The
//! visibility pass, on bit rows, is `sight.rs` (tested against MiniGrid's loops as written).
//!
//! One file (~600 lines): MiniGrid's semantics in one place, to compare line by line with the
//! real package.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

pub use super::sight::VIEW;
/// Length of a flattened observation: 7 × 7 × 3.
pub const OBS_LEN: usize = VIEW * VIEW * 3;
/// MiniGrid's maxima per channel (object, colour, state), used to scale observations to [0, 1].
pub const OBS_MAX: [f32; 3] = [10.0, 5.0, 2.0];

/// MiniGrid's `OBJECT_TO_IDX` for the objects this world uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u8)]
pub enum ObjectKind {
    Empty = 1,
    Wall = 2,
    Door = 4,
    Key = 5,
    Ball = 6,
}

/// MiniGrid's `COLOR_TO_IDX`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u8)]
pub enum Color {
    Red = 0,
    Green = 1,
    Blue = 2,
    Purple = 3,
    Yellow = 4,
    Grey = 5,
}

impl Color {
    pub const ALL: [Color; 6] = [
        Color::Red,
        Color::Green,
        Color::Blue,
        Color::Purple,
        Color::Yellow,
        Color::Grey,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Color::Red => "red",
            Color::Green => "green",
            Color::Blue => "blue",
            Color::Purple => "purple",
            Color::Yellow => "yellow",
            Color::Grey => "grey",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Color {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Color {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Color::ALL
            .into_iter()
            .find(|c| c.name() == s.trim().to_ascii_lowercase())
            .ok_or_else(|| {
                format!(
                    "unknown colour {s:?} (expected one of red, green, blue, purple, yellow, grey)"
                )
            })
    }
}

/// MiniGrid's door `STATE_TO_IDX`: open 0, closed 1, locked 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u8)]
pub enum DoorState {
    Open = 0,
    Closed = 1,
    Locked = 2,
}

/// MiniGrid's seven discrete actions, in its order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u8)]
pub enum Action {
    Left = 0,
    Right = 1,
    Forward = 2,
    Pickup = 3,
    Drop = 4,
    Toggle = 5,
    Done = 6,
}

impl Action {
    pub const COUNT: usize = 7;
    pub const ALL: [Action; 7] = [
        Action::Left,
        Action::Right,
        Action::Forward,
        Action::Pickup,
        Action::Drop,
        Action::Toggle,
        Action::Done,
    ];

    pub fn from_index(i: usize) -> Option<Action> {
        Action::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Action::Left => "left",
            Action::Right => "right",
            Action::Forward => "forward",
            Action::Pickup => "pickup",
            Action::Drop => "drop",
            Action::Toggle => "toggle",
            Action::Done => "done",
        }
    }
}

impl FromStr for Action {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim().to_ascii_lowercase();
        if let Ok(i) = s.parse::<usize>() {
            return Action::from_index(i)
                .ok_or_else(|| format!("action index {i} out of range 0..7"));
        }
        Action::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            format!("unknown action {s:?} (expected left, right, forward, pickup, drop, toggle, done or 0..6)")
        })
    }
}

/// One grid cell; `Empty` is MiniGrid's `None`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Cell {
    Empty,
    Wall,
    Door { color: Color, state: DoorState },
    Key(Color),
    Ball(Color),
}

impl Cell {
    /// MiniGrid's `WorldObj.encode()`; `None` cells encode as (empty, 0, 0).
    #[inline]
    pub fn encode(self) -> [u8; 3] {
        match self {
            Cell::Empty => [ObjectKind::Empty as u8, 0, 0],
            Cell::Wall => [ObjectKind::Wall as u8, Color::Grey as u8, 0],
            Cell::Door { color, state } => [ObjectKind::Door as u8, color as u8, state as u8],
            Cell::Key(c) => [ObjectKind::Key as u8, c as u8, 0],
            Cell::Ball(c) => [ObjectKind::Ball as u8, c as u8, 0],
        }
    }

    /// The cell as the world stores it: `encode()` in the low three bytes and `see_behind()`
    /// in bit 24, so the view reads a cell's code and its occlusion with no branch on its kind.
    #[inline]
    fn code(self) -> u32 {
        let [kind, color, state] = self.encode();
        u32::from_le_bytes([kind, color, state, u8::from(self.see_behind())])
    }

    /// The cell of a [`Cell::code`].
    #[inline]
    fn from_code(code: u32) -> Cell {
        let [kind, color, state, _] = code.to_le_bytes();
        let color = Color::ALL[usize::from(color)];
        match kind {
            1 => Cell::Empty,
            2 => Cell::Wall,
            4 => Cell::Door {
                color,
                state: [DoorState::Open, DoorState::Closed, DoorState::Locked][usize::from(state)],
            },
            5 => Cell::Key(color),
            6 => Cell::Ball(color),
            _ => unreachable!("cell code {code:#x} was not made by Cell::code"),
        }
    }

    /// Whether the agent may stand here (`None` or `can_overlap`: only open doors).
    #[inline]
    pub fn walkable(self) -> bool {
        matches!(
            self,
            Cell::Empty
                | Cell::Door {
                    state: DoorState::Open,
                    ..
                }
        )
    }

    /// MiniGrid's `see_behind`: walls and closed/locked doors block sight.
    #[inline]
    pub fn see_behind(self) -> bool {
        match self {
            Cell::Wall => false,
            Cell::Door { state, .. } => state == DoorState::Open,
            _ => true,
        }
    }

    #[inline]
    pub fn can_pickup(self) -> bool {
        matches!(self, Cell::Key(_) | Cell::Ball(_))
    }
}

/// Unit vectors of MiniGrid's `DIR_TO_VEC`: 0 east, 1 south, 2 west, 3 north.
pub const DIR_TO_VEC: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// What a step changed, for tasks that reward events.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepEvent {
    /// A door at this position changed state; `true` if it is now open.
    pub door_toggled: Option<((usize, usize), bool)>,
}

/// What one observation shows: the visible grid cells and where the agent stood.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VisibleCells {
    pub agent: (usize, usize),
    pub cells: Vec<((usize, usize), Cell)>,
}

/// Wall cells stored around the grid on each side: the 7×7 view reaches at most `VIEW − 1`
/// cells from the agent, so it reads them without bounds checks, and Minigrid shows cells
/// outside the grid as walls.
const PAD: usize = VIEW - 1;

/// A square MiniGrid world with its agent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct World {
    size: usize,
    /// Each cell's [`Cell::code`], row-major, `size + 2·PAD` a side: the grid at (PAD, PAD),
    /// walls around it.
    codes: Vec<u32>,
    pub agent_pos: (usize, usize),
    pub agent_dir: u8,
    pub carrying: Option<Cell>,
    pub see_through_walls: bool,
}

impl World {
    /// An empty `size`×`size` room with MiniGrid's outer wall border.
    pub fn new(size: usize, see_through_walls: bool) -> World {
        assert!(size >= 3, "a grid needs at least 3 cells per side");
        let stride = size + 2 * PAD;
        let mut codes = vec![Cell::Wall.code(); stride * stride];
        for y in 1..size - 1 {
            let row = (y + PAD) * stride + PAD;
            codes[row + 1..row + size - 1].fill(Cell::Empty.code());
        }
        World {
            size,
            codes,
            agent_pos: (1, 1),
            agent_dir: 0,
            carrying: None,
            see_through_walls,
        }
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// A fingerprint of the whole state (cells, agent, carried object), to spot revisits.
    /// A multiply-rotate hash (FxHash's step) over the cells' encodings: a few ns per cell,
    /// against ~4 for SipHash, since training calls it on every step.
    pub fn state_key(&self) -> u64 {
        const K: u64 = 0x517c_c1b7_2722_0a95;
        let mix = |h: u64, v: u64| (h.rotate_left(5) ^ v).wrapping_mul(K);
        // A cell's Minigrid bytes, without the see-behind flag (it follows from the kind).
        let pack = |code: u32| u64::from(code & 0xff_ffff);
        let agent = self.agent_pos.0 as u64
            | (self.agent_pos.1 as u64) << 16
            | u64::from(self.agent_dir) << 32
            | self.carrying.map_or(0, |c| pack(c.code()) | 1 << 24) << 40;
        self.grid_rows()
            .flatten()
            .fold(mix(0, agent), |h, &c| mix(h, pack(c)))
    }

    /// The grid's rows of codes, top to bottom, without the padding.
    fn grid_rows(&self) -> impl Iterator<Item = &[u32]> {
        let stride = self.size + 2 * PAD;
        (0..self.size).map(move |y| &self.codes[(y + PAD) * stride + PAD..][..self.size])
    }

    /// Index in `codes` of grid position (x, y); panics outside the grid.
    #[inline]
    fn index(&self, x: usize, y: usize) -> usize {
        assert!(
            x < self.size && y < self.size,
            "({x}, {y}) is outside the {0}x{0} grid",
            self.size
        );
        (y + PAD) * (self.size + 2 * PAD) + x + PAD
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Cell {
        Cell::from_code(self.codes[self.index(x, y)])
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, cell: Cell) {
        let k = self.index(x, y);
        self.codes[k] = cell.code();
    }

    /// The cell in front of the agent (MiniGrid's `front_pos`), if it is inside the grid.
    #[inline]
    pub fn front_pos(&self) -> Option<(usize, usize)> {
        let (dx, dy) = DIR_TO_VEC[self.agent_dir as usize];
        let x = self.agent_pos.0 as i32 + dx;
        let y = self.agent_pos.1 as i32 + dy;
        let n = self.size as i32;
        (x >= 0 && y >= 0 && x < n && y < n).then_some((x as usize, y as usize))
    }

    /// Applies one action with MiniGrid's exact effects.
    pub fn step(&mut self, action: Action) -> StepEvent {
        let mut event = StepEvent::default();
        match action {
            Action::Left => self.agent_dir = (self.agent_dir + 3) % 4,
            Action::Right => self.agent_dir = (self.agent_dir + 1) % 4,
            Action::Forward => {
                if let Some((x, y)) = self.front_pos()
                    && self.get(x, y).walkable()
                {
                    self.agent_pos = (x, y);
                }
            }
            Action::Pickup => {
                if let Some((x, y)) = self.front_pos() {
                    let cell = self.get(x, y);
                    if cell.can_pickup() && self.carrying.is_none() {
                        self.carrying = Some(cell);
                        self.set(x, y, Cell::Empty);
                    }
                }
            }
            Action::Drop => {
                if let Some((x, y)) = self.front_pos()
                    && self.get(x, y) == Cell::Empty
                    && let Some(carried) = self.carrying.take()
                {
                    self.set(x, y, carried);
                }
            }
            Action::Toggle => {
                if let Some((x, y)) = self.front_pos()
                    && let Cell::Door { color, state } = self.get(x, y)
                {
                    let new_state = match state {
                        DoorState::Locked => match self.carrying {
                            Some(Cell::Key(k)) if k == color => DoorState::Open,
                            _ => DoorState::Locked,
                        },
                        DoorState::Open => DoorState::Closed,
                        DoorState::Closed => DoorState::Open,
                    };
                    if new_state != state {
                        self.set(
                            x,
                            y,
                            Cell::Door {
                                color,
                                state: new_state,
                            },
                        );
                        event.door_toggled = Some(((x, y), new_state == DoorState::Open));
                    }
                }
            }
            Action::Done => {}
        }
        event
    }

    /// World coordinates of view cell (i, j); the agent sits at (3, 6) looking towards j = 0.
    #[inline]
    fn view_to_world(&self, i: usize, j: usize) -> (i32, i32) {
        let (fx, fy) = DIR_TO_VEC[self.agent_dir as usize];
        let (rx, ry) = DIR_TO_VEC[(self.agent_dir as usize + 1) % 4];
        let forward = (VIEW - 1 - j) as i32;
        let lateral = i as i32 - (VIEW / 2) as i32;
        (
            self.agent_pos.0 as i32 + forward * fx + lateral * rx,
            self.agent_pos.1 as i32 + forward * fy + lateral * ry,
        )
    }

    /// The 7×7 view's cell codes, indexed `[i][j]` (outside the grid reads as wall), and which
    /// cells are seen: bit i of row j (MiniGrid's `process_vis`, unless walls are transparent).
    #[inline]
    fn view(&self) -> ([[u32; VIEW]; VIEW], [u8; VIEW]) {
        let stride = (self.size + 2 * PAD) as isize;
        let (fx, fy) = DIR_TO_VEC[self.agent_dir as usize];
        let (rx, ry) = DIR_TO_VEC[(self.agent_dir as usize + 1) % 4];
        let (forward, right) = (
            (fx as isize) + (fy as isize) * stride,
            (rx as isize) + (ry as isize) * stride,
        );
        // View cell (0, 0): VIEW − 1 cells ahead, VIEW / 2 to the left; i steps right, j back.
        let agent = self.index(self.agent_pos.0, self.agent_pos.1) as isize;
        let origin = agent + (VIEW as isize - 1) * forward - (VIEW as isize / 2) * right;
        let mut view = [[0; VIEW]; VIEW];
        let mut see_behind = [0u8; VIEW];
        for (i, column) in view.iter_mut().enumerate() {
            let top = origin + i as isize * right;
            for (j, code) in column.iter_mut().enumerate() {
                *code = self.codes[(top - j as isize * forward) as usize];
                see_behind[j] |= ((*code >> 24) as u8) << i;
            }
        }
        let seen = match self.see_through_walls {
            true => [(1 << VIEW) - 1; VIEW],
            false => super::sight::process_vis(see_behind),
        };
        (view, seen)
    }

    /// Writes MiniGrid's `gen_obs()["image"]`, flattened as `(i * 7 + j) * 3 + channel`.
    pub fn observe_into(&self, out: &mut [u8]) {
        let out: &mut [u8; OBS_LEN] = out
            .try_into()
            .expect("observation buffer must hold 147 values");
        let (view, seen) = self.view();
        for (i, column) in view.iter().enumerate() {
            for (j, &code) in column.iter().enumerate() {
                // All ones for a seen cell, else zero: unseen cells encode as (0, 0, 0).
                let keep = 0u32.wrapping_sub(u32::from(seen[j] >> i & 1));
                let [kind, color, state, _] = (code & keep).to_le_bytes();
                out[(i * VIEW + j) * 3..][..3].copy_from_slice(&[kind, color, state]);
            }
        }
        // The agent's own cell, always seen, shows what it carries.
        let agent = (VIEW / 2 * VIEW + VIEW - 1) * 3;
        out[agent..agent + 3].copy_from_slice(&self.carrying.unwrap_or(Cell::Empty).encode());
    }

    pub fn observe(&self) -> [u8; OBS_LEN] {
        let mut obs = [0u8; OBS_LEN];
        self.observe_into(&mut obs);
        obs
    }

    /// The grid cells the observation shows (inside the 7×7 view and not occluded), with
    /// their world positions; cells of the view outside the grid are left out.
    pub fn visible_cells(&self) -> VisibleCells {
        let (view, seen) = self.view();
        let n = self.size as i32;
        let mut cells = Vec::with_capacity(VIEW * VIEW);
        for (i, column) in view.iter().enumerate() {
            for (j, &code) in column.iter().enumerate() {
                let (x, y) = self.view_to_world(i, j);
                if seen[j] >> i & 1 == 1 && x >= 0 && y >= 0 && x < n && y < n {
                    cells.push(((x as usize, y as usize), Cell::from_code(code)));
                }
            }
        }
        VisibleCells {
            agent: self.agent_pos,
            cells,
        }
    }

    /// The doors the agent sees now: those the observation shows (inside the 7×7 view and
    /// not occluded), with their world positions. The agent's own cell shows what it
    /// carries, never the door it stands in.
    pub fn visible_doors(&self) -> Vec<((usize, usize), Color, DoorState)> {
        let visible = self.visible_cells();
        visible
            .cells
            .into_iter()
            .filter(|&(pos, _)| pos != visible.agent)
            .filter_map(|(pos, cell)| match cell {
                Cell::Door { color, state } => Some((pos, color, state)),
                _ => None,
            })
            .collect()
    }

    /// All doors in row-major order.
    pub fn doors(&self) -> impl Iterator<Item = ((usize, usize), Color, DoorState)> + '_ {
        self.grid_rows().enumerate().flat_map(|(y, row)| {
            row.iter()
                .enumerate()
                .filter_map(move |(x, &c)| match Cell::from_code(c) {
                    Cell::Door { color, state } => Some(((x, y), color, state)),
                    _ => None,
                })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::sight::tests::minigrid_process_vis;
    use rand::{Rng, SeedableRng};

    type Seen = ((usize, usize), Cell);

    /// The observation and the visible cells as MiniGrid computes them, cell by cell: each
    /// view cell's world position, walls outside the grid, MiniGrid's visibility loops as
    /// written, the carried object at the agent's cell (what 1fcfe76's world did before the
    /// cells were stored as codes in a padded grid).
    fn reference_view(w: &World) -> ([u8; OBS_LEN], Vec<Seen>) {
        let n = w.size() as i32;
        let inside = |(x, y): (i32, i32)| x >= 0 && y >= 0 && x < n && y < n;
        let cell = |i, j| {
            let (x, y) = w.view_to_world(i, j);
            match inside((x, y)) {
                true => w.get(x as usize, y as usize),
                false => Cell::Wall,
            }
        };
        let visible = match w.see_through_walls {
            true => [[true; VIEW]; VIEW],
            false => minigrid_process_vis(std::array::from_fn(|i| {
                std::array::from_fn(|j| cell(i, j).see_behind())
            })),
        };
        let (mut obs, mut cells) = ([0u8; OBS_LEN], Vec::new());
        for i in 0..VIEW {
            for j in 0..VIEW {
                if !visible[i][j] {
                    continue;
                }
                let code = match (i, j) == (VIEW / 2, VIEW - 1) {
                    true => w.carrying.unwrap_or(Cell::Empty).encode(),
                    false => cell(i, j).encode(),
                };
                obs[(i * VIEW + j) * 3..][..3].copy_from_slice(&code);
                let (x, y) = w.view_to_world(i, j);
                if inside((x, y)) {
                    cells.push(((x as usize, y as usize), cell(i, j)));
                }
            }
        }
        (obs, cells)
    }

    fn random_cell(rng: &mut impl Rng) -> Cell {
        let color = Color::ALL[rng.random_range(0..Color::ALL.len())];
        let state = [DoorState::Open, DoorState::Closed, DoorState::Locked][rng.random_range(0..3)];
        match rng.random_range(0..10) {
            0..=3 => Cell::Empty,
            4 | 5 => Cell::Wall,
            6 | 7 => Cell::Door { color, state },
            8 => Cell::Key(color),
            _ => Cell::Ball(color),
        }
    }

    #[test]
    fn observation_and_visible_cells_are_minigrids_cell_by_cell() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for case in 0..30_000 {
            // Every size up to 12, and the largest a task allows.
            let size = if case % 50 == 0 { 32 } else { 3 + case % 10 };
            let mut w = World::new(size, rng.random_bool(0.2));
            for y in 0..size {
                for x in 0..size {
                    if rng.random_bool(0.5) {
                        w.set(x, y, random_cell(&mut rng));
                    }
                }
            }
            // Anywhere in the grid, the border too, facing any way, carrying anything.
            w.agent_pos = (rng.random_range(0..size), rng.random_range(0..size));
            w.agent_dir = rng.random_range(0..4);
            w.carrying = rng.random_bool(0.3).then(|| random_cell(&mut rng));
            let (obs, cells) = reference_view(&w);
            assert_eq!(w.observe(), obs, "case {case}: {w:?}");
            assert_eq!(w.visible_cells().cells, cells, "case {case}");
        }
    }

    #[test]
    fn every_cell_round_trips_through_its_code() {
        for color in Color::ALL {
            for state in [DoorState::Open, DoorState::Closed, DoorState::Locked] {
                for cell in [
                    Cell::Empty,
                    Cell::Wall,
                    Cell::Door { color, state },
                    Cell::Key(color),
                    Cell::Ball(color),
                ] {
                    assert_eq!(Cell::from_code(cell.code()), cell);
                    assert_eq!(cell.code() >> 24 == 1, cell.see_behind());
                }
            }
        }
    }

    #[test]
    fn agent_cell_shows_carried_object() {
        let mut w = World::new(5, true);
        w.agent_pos = (2, 2);
        w.carrying = Some(Cell::Key(Color::Blue));
        let obs = w.observe();
        let k = (3 * VIEW + 6) * 3;
        assert_eq!(&obs[k..k + 3], &[5, 2, 0]);
    }

    #[test]
    fn locked_door_needs_matching_key() {
        let mut w = World::new(5, true);
        w.agent_pos = (1, 1);
        w.agent_dir = 0;
        w.set(
            2,
            1,
            Cell::Door {
                color: Color::Red,
                state: DoorState::Locked,
            },
        );
        w.carrying = Some(Cell::Key(Color::Blue));
        assert_eq!(w.step(Action::Toggle).door_toggled, None);
        w.carrying = Some(Cell::Key(Color::Red));
        assert_eq!(w.step(Action::Toggle).door_toggled, Some(((2, 1), true)));
        assert_eq!(w.step(Action::Toggle).door_toggled, Some(((2, 1), false)));
        assert_eq!(
            w.get(2, 1),
            Cell::Door {
                color: Color::Red,
                state: DoorState::Closed
            }
        );
    }

    #[test]
    fn closed_door_in_a_wall_occludes_when_walls_are_opaque() {
        let mut w = World::new(9, false);
        w.agent_pos = (4, 7);
        w.agent_dir = 3; // north
        for x in 1..8 {
            w.set(x, 6, Cell::Wall);
        }
        w.set(
            4,
            6,
            Cell::Door {
                color: Color::Green,
                state: DoorState::Closed,
            },
        );
        let obs = w.observe();
        // The door is seen straight ahead (view (3, 5)); everything behind it is unseen.
        assert_eq!(&obs[(3 * VIEW + 5) * 3..(3 * VIEW + 5) * 3 + 3], &[4, 1, 1]);
        for i in 0..VIEW {
            assert_eq!(obs[(i * VIEW + 4) * 3], 0, "view ({i}, 4) should be unseen");
        }
        w.see_through_walls = true;
        assert_eq!(w.observe()[(3 * VIEW + 4) * 3], ObjectKind::Empty as u8);
    }
}
