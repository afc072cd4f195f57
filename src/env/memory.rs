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

use super::grid::{Cell, Color, DIR_TO_VEC, DoorState, VIEW, World};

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
        let mut memory = DoorMemory {
            last_seen: Default::default(),
            doors: world.doors().map(|(pos, _, _)| pos).collect(),
        };
        memory.observe(world);
        memory
    }

    /// Records the doors the agent sees in `world` now.
    pub fn observe(&mut self, world: &World) {
        let reach = (VIEW - 1) as i32;
        let in_window = |&pos: &(usize, usize)| {
            let (ahead, right) = egocentric(world, pos);
            (0..=reach).contains(&ahead) && right.abs() <= reach / 2
        };
        // Seeing a door again changes the memory only if it is not the one remembered for its
        // colour or its state changed; most steps see only doors already recorded.
        let news = |&(x, y): &(usize, usize)| match world.get(x, y) {
            Cell::Door { color, state } => {
                self.last_seen[color.index()] != Some(((x, y), state == DoorState::Open))
            }
            _ => false,
        };
        if !self.doors.iter().filter(|d| in_window(d)).any(news) {
            return;
        }
        for (pos, color, state) in world.visible_doors() {
            self.remember(color, pos, state == DoorState::Open);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Action, Cell};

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
}
