//! The grid world: MiniGrid 3.x objects, dynamics and the egocentric observation.
//!
//! Indices, door states, action effects and the 7×7×3 view (rotation, out-of-grid walls,
//! `process_vis` occlusion, the carried object at the agent's cell) follow Farama Minigrid
//! exactly; `tests/golden.rs` replays observations recorded from the real package.
//!
//! One file (~500 lines): MiniGrid's semantics in one place, to compare line by line with the
//! real package.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Side of the square egocentric view (MiniGrid's default `agent_view_size`).
pub const VIEW: usize = 7;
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

/// A square MiniGrid world with its agent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct World {
    size: usize,
    cells: Vec<Cell>,
    pub agent_pos: (usize, usize),
    pub agent_dir: u8,
    pub carrying: Option<Cell>,
    pub see_through_walls: bool,
}

impl World {
    /// An empty `size`×`size` room with MiniGrid's outer wall border.
    pub fn new(size: usize, see_through_walls: bool) -> World {
        assert!(size >= 3, "a grid needs at least 3 cells per side");
        let mut cells = vec![Cell::Empty; size * size];
        for i in 0..size {
            cells[i] = Cell::Wall;
            cells[(size - 1) * size + i] = Cell::Wall;
            cells[i * size] = Cell::Wall;
            cells[i * size + size - 1] = Cell::Wall;
        }
        World {
            size,
            cells,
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
        let pack = |c: Cell| {
            let [a, b, s] = c.encode();
            u64::from(a) | u64::from(b) << 8 | u64::from(s) << 16
        };
        let agent = self.agent_pos.0 as u64
            | (self.agent_pos.1 as u64) << 16
            | u64::from(self.agent_dir) << 32
            | self.carrying.map_or(0, |c| pack(c) | 1 << 24) << 40;
        self.cells
            .iter()
            .fold(mix(0, agent), |h, &c| mix(h, pack(c)))
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Cell {
        self.cells[y * self.size + x]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, cell: Cell) {
        self.cells[y * self.size + x] = cell;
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

    /// The 7×7 view as cells, indexed `[i][j]`; outside the grid reads as wall.
    #[inline]
    fn view_cells(&self) -> [[Cell; VIEW]; VIEW] {
        let mut view = [[Cell::Wall; VIEW]; VIEW];
        let n = self.size as i32;
        for (i, column) in view.iter_mut().enumerate() {
            for (j, cell) in column.iter_mut().enumerate() {
                let (x, y) = self.view_to_world(i, j);
                if x >= 0 && y >= 0 && x < n && y < n {
                    *cell = self.get(x as usize, y as usize);
                }
            }
        }
        view
    }

    /// Writes MiniGrid's `gen_obs()["image"]`, flattened as `(i * 7 + j) * 3 + channel`.
    pub fn observe_into(&self, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            OBS_LEN,
            "observation buffer must hold 147 values"
        );
        let view = self.view_cells();
        let visible = if self.see_through_walls {
            [[true; VIEW]; VIEW]
        } else {
            process_vis(&view)
        };
        for i in 0..VIEW {
            for j in 0..VIEW {
                let code = if !visible[i][j] {
                    [0, 0, 0]
                } else if i == VIEW / 2 && j == VIEW - 1 {
                    self.carrying.unwrap_or(Cell::Empty).encode()
                } else {
                    view[i][j].encode()
                };
                out[(i * VIEW + j) * 3..(i * VIEW + j) * 3 + 3].copy_from_slice(&code);
            }
        }
    }

    pub fn observe(&self) -> [u8; OBS_LEN] {
        let mut obs = [0u8; OBS_LEN];
        self.observe_into(&mut obs);
        obs
    }

    /// The grid cells the observation shows (inside the 7×7 view and not occluded), with
    /// their world positions; cells of the view outside the grid are left out.
    pub fn visible_cells(&self) -> VisibleCells {
        let view = self.view_cells();
        let visible = if self.see_through_walls {
            [[true; VIEW]; VIEW]
        } else {
            process_vis(&view)
        };
        let n = self.size as i32;
        let mut cells = Vec::with_capacity(VIEW * VIEW);
        for (i, column) in view.iter().enumerate() {
            for (j, &cell) in column.iter().enumerate() {
                let (x, y) = self.view_to_world(i, j);
                if visible[i][j] && x >= 0 && y >= 0 && x < n && y < n {
                    cells.push(((x as usize, y as usize), cell));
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
        self.cells.iter().enumerate().filter_map(|(k, c)| match *c {
            Cell::Door { color, state } => Some(((k % self.size, k / self.size), color, state)),
            _ => None,
        })
    }
}

/// MiniGrid's `Grid.process_vis`: sight spreads from the agent's cell forward and sideways,
/// stopped by cells that cannot be seen behind.
fn process_vis(view: &[[Cell; VIEW]; VIEW]) -> [[bool; VIEW]; VIEW] {
    let mut mask = [[false; VIEW]; VIEW];
    mask[VIEW / 2][VIEW - 1] = true;
    for j in (0..VIEW).rev() {
        for i in 0..VIEW - 1 {
            if !mask[i][j] || !view[i][j].see_behind() {
                continue;
            }
            mask[i + 1][j] = true;
            if j > 0 {
                mask[i + 1][j - 1] = true;
                mask[i][j - 1] = true;
            }
        }
        for i in (1..VIEW).rev() {
            if !mask[i][j] || !view[i][j].see_behind() {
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

#[cfg(test)]
mod tests {
    use super::*;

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
