//! Door memory: where the agent has seen each door colour in this episode, for skills that
//! remember what left their 7×7 view.
//!
//! A memoryless skill that cannot see its door has to search, and on a multi-door task it
//! searches again for a door an earlier stage walked past. The memory is the agent's own
//! record of its observations: after the reset and after every step, each door the
//! observation shows (inside the view and not occluded) is recorded with its world position
//! and whether it was open. Skills read it egocentrically, per colour in [`Color::ALL`]
//! order, as four values (raw, before scaling by [`MEMORY_SCALE`]):
//!
//! - `known`: 1 once a door of this colour has been seen, else 0 (then all four are 0);
//! - `open`: 1 if it was open when last seen;
//! - `ahead`: cells from the agent to the door along the facing direction (negative: behind);
//! - `right`: cells from the agent to the door to its right (negative: to its left).
//!
//! Any MiniGrid client can compute the same from `env.agent_pos`, `env.agent_dir` and the
//! image it observes.

use super::grid::{Cell, Color, DIR_TO_VEC, DoorState, VIEW, VisibleCells, World};

/// Values per colour: known, open, ahead, right.
pub const MEMORY_PER_COLOR: usize = 4;
/// Length of the door-memory part of a skill input: six colours × four values.
pub const MEMORY_LEN: usize = Color::ALL.len() * MEMORY_PER_COLOR;
/// Divisors applied to (known, open, ahead, right): offsets are in units of the view's reach.
pub const MEMORY_SCALE: [f32; MEMORY_PER_COLOR] = [1.0, 1.0, (VIEW - 1) as f32, (VIEW - 1) as f32];

/// Divides raw door-memory values (a whole number of colours' worth) by [`MEMORY_SCALE`].
pub fn scale_memory(raw: &[i32], out: &mut [f32]) {
    assert_eq!(raw.len(), out.len(), "one scaled value per raw value");
    for (k, (&v, o)) in raw.iter().zip(out.iter_mut()).enumerate() {
        *o = v as f32 / MEMORY_SCALE[k % MEMORY_PER_COLOR];
    }
}

/// `(ahead, right)`: cells from the agent in `world` to `pos` along its heading and to its
/// right.
fn egocentric(world: &World, (x, y): (usize, usize)) -> (i32, i32) {
    let (fx, fy) = DIR_TO_VEC[world.agent_dir as usize];
    let (rx, ry) = DIR_TO_VEC[(world.agent_dir as usize + 1) % 4];
    let dx = x as i32 - world.agent_pos.0 as i32;
    let dy = y as i32 - world.agent_pos.1 as i32;
    (dx * fx + dy * fy, dx * rx + dy * ry)
}

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DoorMemory {
    /// Per colour: where its door was last seen, and whether it was open then.
    last_seen: [Option<((usize, usize), bool)>; Color::ALL.len()],
    /// Where the world's doors are (doors never move), to skip the visibility computation
    /// on the many steps where no door inside the view could change the memory.
    doors: Vec<(usize, usize)>,
}

impl DoorMemory {
    /// An empty memory for `world` (whose doors are found now), then what it sees.
    pub fn new(world: &World) -> DoorMemory {
        let mut memory = DoorMemory::empty(world);
        memory.observe(world);
        memory
    }

    /// Nothing seen yet of `world`'s doors.
    pub fn empty(world: &World) -> DoorMemory {
        DoorMemory {
            last_seen: Default::default(),
            doors: world.doors().map(|(pos, _, _)| pos).collect(),
        }
    }

    /// Records the doors the agent sees in `world` now.
    pub fn observe(&mut self, world: &World) {
        if self.may_change(world) {
            self.record(&world.visible_cells());
        }
    }

    /// Whether what the agent sees in `world` could change the memory: seeing a door again
    /// changes it only if it is not the one remembered for its colour or its state changed,
    /// and most steps see only doors already recorded, so they skip the visibility computation.
    pub fn may_change(&self, world: &World) -> bool {
        let reach = (VIEW - 1) as i32;
        let in_window = |&pos: &(usize, usize)| {
            let (ahead, right) = egocentric(world, pos);
            (0..=reach).contains(&ahead) && right.abs() <= reach / 2
        };
        let news = |&(x, y): &(usize, usize)| match world.get(x, y) {
            Cell::Door { color, state } => {
                self.last_seen[color.index()] != Some(((x, y), state == DoorState::Open))
            }
            _ => false,
        };
        self.doors.iter().filter(|d| in_window(d)).any(news)
    }

    /// Records the doors among `visible` (as [`World::visible_cells`] lists them for the agent
    /// at `agent`), except the one in the agent's own cell, which the image does not show.
    pub fn record(&mut self, visible: &VisibleCells) {
        for &(pos, cell) in &visible.cells {
            if let (Cell::Door { color, state }, false) = (cell, pos == visible.agent) {
                self.remember(color, pos, state == DoorState::Open);
            }
        }
    }

    /// Records a door as seen (training uses it to start episodes with prior sightings).
    pub fn remember(&mut self, color: Color, pos: (usize, usize), open: bool) {
        self.last_seen[color.index()] = Some((pos, open));
    }

    pub fn knows(&self, color: Color) -> bool {
        self.last_seen[color.index()].is_some()
    }

    /// The raw egocentric values (see the module docs) relative to the agent in `world`.
    pub fn raw(&self, world: &World) -> [i32; MEMORY_LEN] {
        let mut out = [0; MEMORY_LEN];
        for (k, seen) in self.last_seen.iter().enumerate() {
            if let Some((pos, open)) = *seen {
                let (ahead, right) = egocentric(world, pos);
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

    /// [`DoorMemory::raw`] divided by [`MEMORY_SCALE`], as networks read it.
    pub fn write_scaled(&self, world: &World, out: &mut [f32]) {
        scale_memory(&self.raw(world), out);
    }
}

/// Values of the unseen-cell counts: never-seen interior cells ahead, right, behind, left.
pub const UNSEEN_LEN: usize = 4;
/// Divisor of the unseen-cell counts as networks read them.
pub const UNSEEN_SCALE: f32 = 8.0;

/// Explored cells: which cells of the grid the agent's observations have shown since the
/// start (after the reset and after every step, every cell the image shows, i.e. every view
/// cell whose type is not MiniGrid's `unseen`). A skill that searches for a door it has never
/// seen reads where the room is still unexplored, relative to itself, as counts of the
/// never-seen interior cells (the outer wall excluded) in four sectors: `(ahead, right)`
/// offsets with `|right| <= |ahead|` are ahead or behind by the sign of `ahead`, the others
/// right or left by the sign of `right`. Without them a greedy skill that has looked around
/// and seen nothing gets the same inputs again and can turn back and forth forever.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExploredCells {
    size: usize,
    /// Bit `x` of row `y` is set once cell `(x, y)` has been seen (grids are at most 64 wide).
    seen: Vec<u64>,
}

impl ExploredCells {
    /// What the agent in `world` has seen at the start: its current view.
    pub fn new(world: &World) -> ExploredCells {
        let mut explored = ExploredCells::empty(world.size());
        explored.record(&world.visible_cells());
        explored
    }

    /// Nothing seen yet in a `size`×`size` grid.
    pub fn empty(size: usize) -> ExploredCells {
        assert!(size <= 64, "explored cells hold grids up to 64 wide");
        ExploredCells {
            size,
            seen: vec![0; size],
        }
    }

    /// Marks the cells the agent sees in `world` now.
    pub fn observe(&mut self, world: &World) {
        if self.may_change(world) {
            self.record(&world.visible_cells());
        }
    }

    /// Whether some grid cell of the agent's 7×7 view window is not marked yet. Most late
    /// steps show nothing new, so they skip the visibility computation; the window is an
    /// axis-aligned block, so this is one mask test per row.
    pub fn may_change(&self, world: &World) -> bool {
        let (reach, half) = ((VIEW - 1) as i64, (VIEW / 2) as i64);
        let (px, py) = (world.agent_pos.0 as i64, world.agent_pos.1 as i64);
        let (xs, ys) = match world.agent_dir {
            0 => ((px, px + reach), (py - half, py + half)),
            1 => ((px - half, px + half), (py, py + reach)),
            2 => ((px - reach, px), (py - half, py + half)),
            _ => ((px - half, px + half), (py - reach, py)),
        };
        let last = self.size as i64 - 1;
        let (x0, x1) = (xs.0.max(0), xs.1.min(last));
        let (y0, y1) = (ys.0.max(0), ys.1.min(last));
        let run = (u64::MAX >> (63 - (x1 - x0))) << x0;
        (y0..=y1).any(|y| self.seen[y as usize] & run != run)
    }

    /// Marks every cell among `visible`.
    pub fn record(&mut self, visible: &VisibleCells) {
        for &(pos, _) in &visible.cells {
            self.mark(pos);
        }
    }

    /// Marks a cell as seen (training starts some episodes with views from before the start,
    /// as a later stage of a multi-door task has).
    pub fn mark(&mut self, (x, y): (usize, usize)) {
        self.seen[y] |= 1 << x;
    }

    pub fn is_seen(&self, (x, y): (usize, usize)) -> bool {
        self.seen[y] >> x & 1 == 1
    }

    /// Never-seen interior cells per sector relative to the agent in `world`: ahead, right,
    /// behind, left (see the type's docs).
    pub fn unseen_sectors(&self, world: &World) -> [i32; UNSEEN_LEN] {
        let mut counts = [0; UNSEEN_LEN];
        for y in 1..self.size - 1 {
            for x in 1..self.size - 1 {
                if self.is_seen((x, y)) {
                    continue;
                }
                counts[sector(egocentric(world, (x, y)))] += 1;
            }
        }
        counts
    }

    /// [`ExploredCells::unseen_sectors`] divided by [`UNSEEN_SCALE`], as networks read it.
    pub fn write_scaled(&self, world: &World, out: &mut [f32]) {
        scale_unseen(&self.unseen_sectors(world), out);
    }
}

/// Divides raw unseen-cell counts by [`UNSEEN_SCALE`].
pub fn scale_unseen(raw: &[i32], out: &mut [f32]) {
    assert_eq!(raw.len(), out.len(), "one scaled value per raw value");
    for (&v, o) in raw.iter().zip(out.iter_mut()) {
        *o = v as f32 / UNSEEN_SCALE;
    }
}

/// The sector (0 ahead, 1 right, 2 behind, 3 left) of an egocentric offset other than the
/// agent's own cell.
pub(crate) fn sector((ahead, right): (i32, i32)) -> usize {
    if right.abs() <= ahead.abs() {
        if ahead > 0 { 0 } else { 2 }
    } else if right > 0 {
        1
    } else {
        3
    }
}

/// What a skill reads of the agent's own record after the MiniGrid image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MemoryInputs {
    /// The image only.
    #[default]
    None,
    /// The door memory ([`MEMORY_LEN`] values).
    Doors,
    /// The door memory, then the unseen-cell counts ([`UNSEEN_LEN`] values).
    DoorsAndUnseen,
}

impl MemoryInputs {
    /// Raw (and scaled) values after the image.
    pub fn len(self) -> usize {
        match self {
            MemoryInputs::None => 0,
            MemoryInputs::Doors => MEMORY_LEN,
            MemoryInputs::DoorsAndUnseen => MEMORY_LEN + UNSEEN_LEN,
        }
    }

    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// Scales raw values (`len()` of them) as networks read them.
    pub fn scale(self, raw: &[i32], out: &mut [f32]) {
        assert_eq!(raw.len(), self.len(), "one raw value per memory input");
        let doors = MEMORY_LEN.min(raw.len());
        scale_memory(&raw[..doors], &mut out[..doors]);
        scale_unseen(&raw[doors..], &mut out[doors..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Action, Cell, Episode};

    fn door(color: Color, state: DoorState) -> Cell {
        Cell::Door { color, state }
    }

    fn values(memory: &DoorMemory, world: &World, color: Color) -> [i32; 4] {
        let raw = memory.raw(world);
        let k = color.index() * MEMORY_PER_COLOR;
        raw[k..k + MEMORY_PER_COLOR].try_into().unwrap()
    }

    #[test]
    fn remembers_a_door_after_it_leaves_the_view() {
        let mut w = World::new(9, false);
        w.set(4, 1, door(Color::Red, DoorState::Closed));
        w.agent_pos = (4, 5);
        w.agent_dir = 3; // facing north (towards y = 0)
        let mut m = DoorMemory::new(&w);
        assert_eq!(values(&m, &w, Color::Red), [1, 0, 4, 0]);
        // Turning right (east): the door is now 4 cells to the left.
        w.step(Action::Right);
        m.observe(&w);
        assert_eq!(values(&m, &w, Color::Red), [1, 0, 0, -4]);
        // Turn again (south): the door is behind, out of view, and still remembered.
        w.step(Action::Right);
        m.observe(&w);
        assert!(!w.visible_doors().iter().any(|d| d.1 == Color::Red));
        assert_eq!(values(&m, &w, Color::Red), [1, 0, -4, 0]);
        // Walking away along the facing direction moves it further behind.
        w.step(Action::Forward);
        m.observe(&w);
        assert_eq!(values(&m, &w, Color::Red), [1, 0, -5, 0]);
        // Other colours were never seen.
        assert_eq!(values(&m, &w, Color::Blue), [0; 4]);
    }

    #[test]
    fn occluded_and_out_of_view_doors_are_not_recorded() {
        let mut w = World::new(9, false);
        // A wall across the room with a closed blue door in it hides the green door behind.
        for x in (1..8).filter(|&x| x != 4) {
            w.set(x, 3, Cell::Wall);
        }
        w.set(4, 3, door(Color::Blue, DoorState::Closed));
        w.set(4, 2, door(Color::Green, DoorState::Open));
        // A yellow door behind the agent.
        w.set(4, 7, door(Color::Yellow, DoorState::Closed));
        w.agent_pos = (4, 5);
        w.agent_dir = 3;
        let mut m = DoorMemory::new(&w);
        assert!(m.knows(Color::Blue));
        assert!(!m.knows(Color::Green), "occluded by the closed door");
        assert!(!m.knows(Color::Yellow), "behind the agent");
        // Opening the blue door reveals the green one; blue is remembered open.
        w.step(Action::Forward);
        w.step(Action::Toggle);
        m.observe(&w);
        assert_eq!(values(&m, &w, Color::Blue), [1, 1, 1, 0]);
        assert_eq!(values(&m, &w, Color::Green), [1, 1, 2, 0]);
    }

    #[test]
    fn skipping_steps_that_cannot_change_the_memory_changes_nothing() {
        use crate::env::TaskSpec;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let spec = TaskSpec::open_one_door(Color::Blue);
        for seed in 0..200 {
            let mut world = spec.generate(seed).world;
            let mut fast = DoorMemory::new(&world);
            let mut full = DoorMemory::default();
            for _ in 0..30 {
                for (pos, color, state) in world.visible_doors() {
                    full.remember(color, pos, state == DoorState::Open);
                }
                assert_eq!(fast.last_seen, full.last_seen, "seed {seed}");
                world.step(crate::env::task::random_action(&mut rng));
                fast.observe(&world);
            }
        }
    }

    #[test]
    fn scaled_values_divide_offsets_by_the_view_reach() {
        let mut w = World::new(9, false);
        w.set(1, 2, door(Color::Grey, DoorState::Open));
        w.agent_pos = (4, 2);
        w.agent_dir = 2; // facing west
        let m = DoorMemory::new(&w);
        let mut scaled = [0f32; MEMORY_LEN];
        m.write_scaled(&w, &mut scaled);
        let k = Color::Grey.index() * MEMORY_PER_COLOR;
        assert_eq!(&scaled[k..k + 4], &[1.0, 1.0, 3.0 / 6.0, 0.0]);
        assert!(
            scaled
                .iter()
                .enumerate()
                .all(|(i, &v)| (k..k + 4).contains(&i) || v == 0.0)
        );
    }

    #[test]
    fn unseen_cells_are_counted_per_egocentric_sector() {
        let mut w = World::new(9, false);
        w.agent_pos = (4, 4);
        w.agent_dir = 3; // north: rows 1..=4 are in view, rows 5..=7 behind
        let mut e = ExploredCells::new(&w);
        // Row 5 (1 behind): |right| <= 1 behind, the others left or right; row 6: |right| <= 2
        // behind; row 7: all behind.
        assert_eq!(e.unseen_sectors(&w), [0, 3, 15, 3]);
        w.step(Action::Right); // east: columns 4..=7 come into view
        e.observe(&w);
        // Left unseen: x 1..=3, y 5..=7, behind and to the right (south) of the agent.
        assert_eq!(e.unseen_sectors(&w), [0, 3, 6, 0]);
        let mut scaled = [0f32; UNSEEN_LEN];
        e.write_scaled(&w, &mut scaled);
        assert_eq!(scaled, [0.0, 3.0 / UNSEEN_SCALE, 6.0 / UNSEEN_SCALE, 0.0]);
    }

    #[test]
    fn cells_behind_a_closed_door_stay_unseen_until_it_opens() {
        let mut w = World::new(9, false);
        for x in (1..8).filter(|&x| x != 4) {
            w.set(x, 3, Cell::Wall);
        }
        w.set(4, 3, door(Color::Blue, DoorState::Closed));
        w.agent_pos = (4, 5);
        w.agent_dir = 3;
        let mut e = ExploredCells::new(&w);
        assert!(e.is_seen((4, 3)), "the door itself is seen");
        assert!(!e.is_seen((4, 2)) && !e.is_seen((1, 1)));
        w.step(Action::Forward);
        w.step(Action::Toggle);
        e.observe(&w);
        assert!(e.is_seen((4, 2)) && e.is_seen((4, 1)));
    }

    #[test]
    fn skipping_steps_that_show_nothing_new_changes_nothing() {
        use crate::env::TaskSpec;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let spec = TaskSpec::open_one_door(Color::Green);
        for seed in 0..200 {
            let mut world = spec.generate(seed).world;
            let mut fast = ExploredCells::new(&world);
            let mut full = fast.clone();
            for _ in 0..30 {
                world.step(crate::env::task::random_action(&mut rng));
                fast.observe(&world);
                for &(pos, _) in &world.visible_cells().cells {
                    full.mark(pos);
                }
                assert_eq!(fast, full, "seed {seed}");
            }
        }
    }

    #[test]
    fn prior_views_explore_cells_and_remember_their_doors() {
        let mut w = World::new(9, false);
        w.set(1, 7, door(Color::Purple, DoorState::Closed));
        w.agent_pos = (7, 1);
        w.agent_dir = 0; // east, facing the wall: sees almost nothing
        let layout = crate::env::Layout::from_world(&w, Some(vec![Color::Purple]));
        let mut ep = Episode::from_layout(&layout).unwrap();
        assert!(!ep.door_memory().knows(Color::Purple));
        let before = ep.explored().unseen_sectors(&ep.world).iter().sum::<i32>();
        ep.add_prior_view((4, 4), 1); // from the middle, facing south
        assert!(ep.door_memory().knows(Color::Purple));
        assert!(ep.explored().is_seen((1, 7)) && ep.explored().is_seen((4, 7)));
        let after = ep.explored().unseen_sectors(&ep.world).iter().sum::<i32>();
        assert!(after < before, "{after} < {before}");
        assert_eq!(ep.world.agent_pos, (7, 1), "the agent does not move");
    }

    #[test]
    fn memory_inputs_scale_their_raw_values_as_written() {
        use crate::env::TaskSpec;
        let mut ep = TaskSpec::open_doors(vec![Color::Red, Color::Blue]).generate(11);
        for a in [
            Action::Left,
            Action::Forward,
            Action::Forward,
            Action::Right,
        ] {
            ep.step(a);
        }
        for kind in [
            MemoryInputs::None,
            MemoryInputs::Doors,
            MemoryInputs::DoorsAndUnseen,
        ] {
            let raw = kind.raw(&ep);
            assert_eq!(raw.len(), kind.len());
            let (mut from_raw, mut written) = (vec![0f32; kind.len()], vec![1f32; kind.len()]);
            kind.scale(&raw, &mut from_raw);
            kind.write_scaled(&ep, &mut written);
            assert_eq!(from_raw, written, "{kind:?}");
        }
        let raw = MemoryInputs::DoorsAndUnseen.raw(&ep);
        assert_eq!(&raw[..MEMORY_LEN], &ep.door_memory().raw(&ep.world));
        assert_eq!(&raw[MEMORY_LEN..], &ep.explored().unseen_sectors(&ep.world));
    }
}
