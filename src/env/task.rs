//! Door-opening tasks over the grid world: `OpenDoors` (an ordered list of colours) and
//! `OpenOneDoor` (one colour among doors of other colours), as in the authors' environment.
//!
//! One file (~540 lines): the tasks, their layouts' generation and their episode rules, which
//! follow the authors' environment together.

use super::grid::{Action, Cell, Color, DoorState, OBS_LEN, World};
use super::layout::Layout;
use super::memory::{DoorMemory, ExploredCells, MEMORY_LEN, MemoryInputs, UNSEEN_LEN};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Largest number of target doors (one per MiniGrid colour).
pub const MAX_DOORS: usize = 6;

/// How seeded episodes of a task are generated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub kind: TaskKind,
    /// Side of the grid including walls (9 gives a 7×7 room).
    pub size: usize,
    pub see_through_walls: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Open `order` in sequence; `distractors` extra closed doors of other colours.
    OpenDoors {
        order: Vec<Color>,
        distractors: usize,
    },
    /// Open `target` among `others` (an inclusive range) doors of other colours, each
    /// independently open or closed with probability 1/2.
    OpenOneDoor {
        target: Color,
        min_others: usize,
        max_others: usize,
    },
}

impl std::fmt::Display for TaskSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.kind {
            TaskKind::OpenDoors { order, distractors } => {
                let names: Vec<&str> = order.iter().map(|c| c.name()).collect();
                write!(f, "OpenDoors({})", names.join(", "))?;
                if *distractors > 0 {
                    write!(f, " + {distractors} distractors")?;
                }
            }
            TaskKind::OpenOneDoor {
                target,
                min_others,
                max_others,
            } => write!(f, "OpenOneDoor({target}, {min_others}–{max_others} others)")?,
        }
        write!(f, " {0}x{0}", self.size)
    }
}

impl TaskSpec {
    pub fn open_doors(order: Vec<Color>) -> TaskSpec {
        TaskSpec {
            kind: TaskKind::OpenDoors {
                order,
                distractors: 0,
            },
            size: 9,
            see_through_walls: false,
        }
    }

    pub fn open_one_door(target: Color) -> TaskSpec {
        TaskSpec {
            kind: TaskKind::OpenOneDoor {
                target,
                min_others: 2,
                max_others: 5,
            },
            size: 9,
            see_through_walls: false,
        }
    }

    /// Door colours whose opening is rewarded, in order.
    pub fn order(&self) -> Vec<Color> {
        match &self.kind {
            TaskKind::OpenDoors { order, .. } => order.clone(),
            TaskKind::OpenOneDoor { target, .. } => vec![*target],
        }
    }

    /// `(N+1)·(size−2)` for OpenDoors with N targets, `3·(size−2)` for OpenOneDoor.
    pub fn max_steps(&self) -> usize {
        match &self.kind {
            TaskKind::OpenDoors { order, .. } => (order.len() + 1) * (self.size - 2),
            TaskKind::OpenOneDoor { .. } => 3 * (self.size - 2),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(5..=32).contains(&self.size) {
            return Err(format!("size must be 5..=32, got {}", self.size));
        }
        let order = self.order();
        for (k, c) in order.iter().enumerate() {
            if order[..k].contains(c) {
                return Err(format!("task order lists {c} twice"));
            }
        }
        let doors = match &self.kind {
            TaskKind::OpenDoors { order, distractors } => {
                if order.is_empty() {
                    return Err("task order must name at least one door".into());
                }
                order.len() + distractors
            }
            TaskKind::OpenOneDoor {
                min_others,
                max_others,
                ..
            } => {
                if min_others > max_others {
                    return Err(format!("min_others {min_others} > max_others {max_others}"));
                }
                1 + max_others
            }
        };
        if doors > MAX_DOORS {
            return Err(format!(
                "{doors} doors requested; at most {MAX_DOORS} (one per colour)"
            ));
        }
        let interior = (self.size - 2) * (self.size - 2);
        if doors + 1 > interior {
            return Err(format!(
                "{doors} doors and the agent do not fit a {0}x{0} grid",
                self.size
            ));
        }
        Ok(())
    }

    /// Generates the seeded episode: doors at distinct random interior cells, the agent at
    /// another random cell with a random direction.
    pub fn generate(&self, seed: u64) -> Episode {
        self.validate().expect("invalid task spec");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let order = self.order();
        let mut others: Vec<Color> = Color::ALL
            .into_iter()
            .filter(|c| !order.contains(c))
            .collect();
        others.shuffle(&mut rng);
        let (n_others, others_open) = match &self.kind {
            TaskKind::OpenDoors { distractors, .. } => (*distractors, false),
            TaskKind::OpenOneDoor {
                min_others,
                max_others,
                ..
            } => (rng.random_range(*min_others..=*max_others), true),
        };
        let mut world = World::new(self.size, self.see_through_walls);
        let inner = self.size - 2;
        let mut cells: Vec<(usize, usize)> = (0..inner * inner)
            .map(|k| (1 + k % inner, 1 + k / inner))
            .collect();
        cells.shuffle(&mut rng);
        let mut free = cells.into_iter();
        for &color in &order {
            let (x, y) = free.next().expect("validated: room for every door");
            world.set(
                x,
                y,
                Cell::Door {
                    color,
                    state: DoorState::Closed,
                },
            );
        }
        for &color in &others[..n_others] {
            let (x, y) = free.next().expect("validated: room for every door");
            let state = if others_open && rng.random_bool(0.5) {
                DoorState::Open
            } else {
                DoorState::Closed
            };
            world.set(x, y, Cell::Door { color, state });
        }
        world.agent_pos = free.next().expect("validated: room for the agent");
        world.agent_dir = rng.random_range(0..4);
        Episode::new(world, order, self.max_steps())
    }
}

/// Names of the environment-state features, in the order of [`Episode::features`].
pub const FEATURE_NAMES: [&str; 11] = [
    "door_open.red",
    "door_open.green",
    "door_open.blue",
    "door_open.purple",
    "door_open.yellow",
    "door_open.grey",
    "agent_x",
    "agent_y",
    "agent_dir",
    "carrying",
    "step_fraction",
];

/// The outcome of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Transition {
    pub reward: f32,
    /// The episode ended by success or failure.
    pub terminated: bool,
    /// The step limit was reached.
    pub truncated: bool,
}

impl Transition {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One episode: a world, an optional door order to open, and its bookkeeping.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub world: World,
    order: Vec<Color>,
    targets: Vec<(usize, usize)>,
    /// Number of target doors opened in order so far.
    progress: usize,
    steps: usize,
    /// `None`: MiniGrid dynamics only, never ends.
    max_steps: Option<usize>,
    done: bool,
    success: bool,
    /// The doors seen so far this episode (see `memory`); part of the agent's record, not of
    /// the world, so a layout does not carry it. Doors added to `world` after the start are
    /// not tracked.
    memory: DoorMemory,
    /// The cells seen so far this episode (see `memory::ExploredCells`), likewise the agent's.
    explored: ExploredCells,
    /// Which of the two records are kept up to date (all, unless the episode serves a
    /// policy that reads less: see [`Episode::track`]).
    tracks: MemoryInputs,
}

/// Records what the agent in `world` sees now in the records `tracks` keeps; one visibility
/// computation serves both, and none is made when neither could change.
fn update_records(
    world: &World,
    memory: &mut DoorMemory,
    explored: &mut ExploredCells,
    tracks: MemoryInputs,
) {
    let doors = tracks != MemoryInputs::None && memory.may_change(world);
    let cells = tracks == MemoryInputs::DoorsAndUnseen && explored.may_change(world);
    if doors || cells {
        let visible = world.visible_cells();
        if doors {
            memory.record(&visible);
        }
        if cells {
            explored.record(&visible);
        }
    }
}

impl Episode {
    fn new(world: World, order: Vec<Color>, max_steps: usize) -> Episode {
        let targets = order
            .iter()
            .map(|c| {
                world
                    .doors()
                    .find(|(_, color, _)| color == c)
                    .map(|(pos, _, _)| pos)
                    .expect("every task colour has a door")
            })
            .collect();
        let free = order.is_empty();
        let mut memory = DoorMemory::empty(&world);
        let mut explored = ExploredCells::empty(world.size());
        let tracks = MemoryInputs::DoorsAndUnseen;
        update_records(&world, &mut memory, &mut explored, tracks);
        Episode {
            world,
            order,
            targets,
            progress: 0,
            steps: 0,
            max_steps: (!free).then_some(max_steps),
            done: false,
            success: false,
            memory,
            explored,
            tracks,
        }
    }

    /// Keeps only the records a policy reading `reads` needs up to date from now on, so an
    /// episode pays only for what it observes (a memoryless policy's episode updates neither).
    /// Both records start again from the current view; call it before the first step.
    pub fn track(&mut self, reads: MemoryInputs) {
        self.tracks = reads;
        self.memory = DoorMemory::empty(&self.world);
        self.explored = ExploredCells::empty(self.world.size());
        update_records(&self.world, &mut self.memory, &mut self.explored, reads);
    }

    /// The records this episode keeps up to date.
    pub fn tracks(&self) -> MemoryInputs {
        self.tracks
    }

    /// An episode from an explicit layout: its task order (if any) with `max_steps = (N+1)(size−2)`.
    pub fn from_layout(layout: &Layout) -> anyhow::Result<Episode> {
        layout.validate()?;
        let world = layout.build_world()?;
        let order = layout.task.clone().unwrap_or_default();
        let max_steps = layout
            .max_steps
            .unwrap_or((order.len() + 1) * (layout.size - 2));
        Ok(Episode::new(world, order, max_steps))
    }

    pub fn layout(&self) -> Layout {
        Layout::from_world(
            &self.world,
            (!self.order.is_empty()).then(|| self.order.clone()),
        )
    }

    pub fn order(&self) -> &[Color] {
        &self.order
    }

    pub fn target_positions(&self) -> &[(usize, usize)] {
        &self.targets
    }

    pub fn progress(&self) -> usize {
        self.progress
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn max_steps(&self) -> Option<usize> {
        self.max_steps
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn is_success(&self) -> bool {
        self.success
    }

    /// Steps the world and scores door openings: +1 for the next door in order, 0 for
    /// re-opening a door already rewarded, −1 and the end for any other door.
    pub fn step(&mut self, action: Action) -> Transition {
        assert!(!self.done, "step called on a finished episode");
        let event = self.world.step(action);
        self.steps += 1;
        update_records(
            &self.world,
            &mut self.memory,
            &mut self.explored,
            self.tracks,
        );
        let mut t = Transition::default();
        if self.order.is_empty() {
            return t;
        }
        if let Some((pos, true)) = event.door_toggled {
            match self.targets.iter().position(|&p| p == pos) {
                Some(k) if k == self.progress => {
                    t.reward = 1.0;
                    self.progress += 1;
                }
                Some(k) if k < self.progress => {}
                _ => {
                    t.reward = -1.0;
                    t.terminated = true;
                }
            }
        }
        if !t.terminated && self.progress == self.targets.len() && self.all_targets_open() {
            t.terminated = true;
            self.success = true;
        }
        if !t.terminated && self.max_steps.is_some_and(|m| self.steps >= m) {
            t.truncated = true;
        }
        self.done = t.done();
        t
    }

    fn all_targets_open(&self) -> bool {
        self.targets.iter().all(|&(x, y)| {
            matches!(
                self.world.get(x, y),
                Cell::Door {
                    state: DoorState::Open,
                    ..
                }
            )
        })
    }

    pub fn observe_into(&self, out: &mut [u8]) {
        self.world.observe_into(out)
    }

    pub fn observe(&self) -> [u8; OBS_LEN] {
        self.world.observe()
    }

    /// The doors the agent has seen this episode.
    pub fn door_memory(&self) -> &DoorMemory {
        &self.memory
    }

    /// Marks a door as seen before the episode started (training starts some episodes with
    /// prior sightings, as a later stage of a multi-door task has).
    pub fn remember_door(&mut self, color: Color, pos: (usize, usize), open: bool) {
        self.memory.remember(color, pos, open);
    }

    /// The scaled door memory relative to the agent now (`memory::MEMORY_LEN` values).
    pub fn door_memory_into(&self, out: &mut [f32]) {
        self.memory.write_scaled(&self.world, out)
    }

    /// The cells the agent has seen this episode.
    pub fn explored(&self) -> &ExploredCells {
        &self.explored
    }

    /// Adds what the agent would have seen from `pos` facing `dir` before the episode
    /// started, to the explored cells and the door memory (training starts some episodes so,
    /// as a later stage of a multi-door task starts after the earlier stages' views).
    pub fn add_prior_view(&mut self, pos: (usize, usize), dir: u8) {
        let mut there = self.world.clone();
        there.agent_pos = pos;
        there.agent_dir = dir;
        let visible = there.visible_cells();
        self.explored.record(&visible);
        self.memory.record(&visible);
    }

    /// The scaled unseen-cell counts relative to the agent now (`memory::UNSEEN_LEN` values).
    pub fn unseen_into(&self, out: &mut [f32]) {
        self.explored.write_scaled(&self.world, out)
    }

    /// Whether the agent can see a door of `color` (it is among the visible view cells).
    pub fn sees_door(&self, color: Color) -> bool {
        let door = super::grid::ObjectKind::Door as u8;
        self.observe()
            .chunks_exact(3)
            .any(|cell| cell[0] == door && cell[1] == color.index() as u8)
    }

    /// The minimal observation `s^m`: open flags of the target doors, in task order.
    pub fn minimal_obs(&self) -> Vec<f32> {
        self.targets
            .iter()
            .map(|&(x, y)| {
                let open = matches!(
                    self.world.get(x, y),
                    Cell::Door {
                        state: DoorState::Open,
                        ..
                    }
                );
                open as u8 as f32
            })
            .collect()
    }

    /// Named environment-state features, see [`FEATURE_NAMES`].
    pub fn features(&self) -> Vec<f32> {
        let mut f = vec![0.0; FEATURE_NAMES.len()];
        for (_, color, state) in self.world.doors() {
            if state == DoorState::Open {
                f[color.index()] = 1.0;
            }
        }
        f[6] = self.world.agent_pos.0 as f32;
        f[7] = self.world.agent_pos.1 as f32;
        f[8] = self.world.agent_dir as f32;
        f[9] = self.world.carrying.is_some() as u8 as f32;
        f[10] = match self.max_steps {
            Some(m) => self.steps as f32 / m as f32,
            None => 0.0,
        };
        f
    }
}

/// A random policy's action, for baselines and tests.
pub fn random_action(rng: &mut impl Rng) -> Action {
    Action::ALL[rng.random_range(0..Action::COUNT)]
}

/// A memory's values read off an episode (beside the episode, which the memory types do not
/// know).
impl MemoryInputs {
    /// The raw values for `episode`'s current state, as a client computes them.
    pub fn raw(self, episode: &Episode) -> Vec<i32> {
        let mut out = Vec::with_capacity(self.len());
        if self != MemoryInputs::None {
            out.extend(episode.door_memory().raw(&episode.world));
        }
        if self == MemoryInputs::DoorsAndUnseen {
            out.extend(episode.explored().unseen_sectors(&episode.world));
        }
        out
    }

    /// The scaled values for `episode`'s current state (`out` holds `len()`).
    pub fn write_scaled(self, episode: &Episode, out: &mut [f32]) {
        if self == MemoryInputs::None {
            return;
        }
        episode.door_memory_into(&mut out[..MEMORY_LEN]);
        if self == MemoryInputs::DoorsAndUnseen {
            episode.unseen_into(&mut out[MEMORY_LEN..MEMORY_LEN + UNSEEN_LEN]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face_and_toggle(ep: &mut Episode, pos: (usize, usize)) -> Transition {
        // Teleport next to the door, facing it: a test shortcut that keeps the step rules.
        let (x, y) = pos;
        let from = [(x - 1, y, 0u8), (x + 1, y, 2), (x, y - 1, 1), (x, y + 1, 3)]
            .into_iter()
            .find(|&(ax, ay, _)| ep.world.get(ax, ay) == Cell::Empty)
            .expect("a free neighbour");
        ep.world.agent_pos = (from.0, from.1);
        ep.world.agent_dir = from.2;
        ep.step(Action::Toggle)
    }

    fn layout_3_doors() -> Episode {
        let layout = Layout::from_json(
            r#"{"size": 9, "agent": {"pos": [1, 1], "dir": 0},
                "doors": [{"pos": [3, 3], "color": "red", "state": "closed"},
                          {"pos": [5, 5], "color": "blue", "state": "closed"},
                          {"pos": [3, 6], "color": "yellow", "state": "closed"},
                          {"pos": [6, 2], "color": "green", "state": "closed"}],
                "task": ["red", "blue", "yellow"]}"#,
        )
        .unwrap();
        Episode::from_layout(&layout).unwrap()
    }

    #[test]
    fn rewards_doors_in_order_and_ends_with_success() {
        let mut ep = layout_3_doors();
        assert_eq!(ep.max_steps(), Some(28));
        assert_eq!(face_and_toggle(&mut ep, (3, 3)).reward, 1.0);
        assert_eq!(ep.minimal_obs(), vec![1.0, 0.0, 0.0]);
        // Closing and re-opening a rewarded door earns nothing and does not end the episode.
        assert_eq!(face_and_toggle(&mut ep, (3, 3)).reward, 0.0);
        assert_eq!(face_and_toggle(&mut ep, (3, 3)), Transition::default());
        assert_eq!(face_and_toggle(&mut ep, (5, 5)).reward, 1.0);
        let last = face_and_toggle(&mut ep, (3, 6));
        assert_eq!((last.reward, last.terminated), (1.0, true));
        assert!(ep.is_success());
    }

    #[test]
    fn wrong_door_is_punished_and_ends() {
        let mut ep = layout_3_doors();
        let t = face_and_toggle(&mut ep, (5, 5));
        assert_eq!((t.reward, t.terminated), (-1.0, true));
        assert!(!ep.is_success());
        let mut ep = layout_3_doors();
        let t = face_and_toggle(&mut ep, (6, 2)); // distractor
        assert_eq!((t.reward, t.terminated), (-1.0, true));
    }

    #[test]
    fn truncates_at_max_steps() {
        let mut ep = layout_3_doors();
        for k in 1..=28 {
            let t = ep.step(Action::Left);
            assert_eq!(t.truncated, k == 28);
        }
        assert!(ep.is_done());
    }

    #[test]
    fn generation_is_seeded_and_valid() {
        let spec = TaskSpec::open_one_door(Color::Red);
        assert_eq!(spec.generate(7), spec.generate(7));
        assert_ne!(spec.generate(7).world, spec.generate(8).world);
        for seed in 0..200 {
            let ep = spec.generate(seed);
            let doors: Vec<_> = ep.world.doors().collect();
            assert!((3..=6).contains(&doors.len()));
            assert_eq!(doors.iter().filter(|d| d.1 == Color::Red).count(), 1);
            assert_eq!(
                ep.world.get(ep.world.agent_pos.0, ep.world.agent_pos.1),
                Cell::Empty
            );
            assert_eq!(ep.max_steps(), Some(21));
        }
        let ep = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]).generate(3);
        assert_eq!(ep.features().len(), FEATURE_NAMES.len());
        assert_eq!(ep.layout().task.unwrap().len(), 3);
    }
}
