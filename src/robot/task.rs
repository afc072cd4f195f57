//! Button tasks over the arena: `PressButtons` (an ordered list of colours, with distractors)
//! and `PressOne` (one colour among buttons of other colours, for the sub-skills); seeded
//! layouts, episodes, their reward rules and observations.

use super::world::{
    AGENT_RADIUS, ARENA, BUTTON_RADIUS, Button, HALF, RANGE_RAYS, REACH, WALL_THICKNESS, WallBox,
    World, agent_shape,
};
use super::{ACTION_LEN, FEATURE_NAMES, OBS_LEN};
use crate::env::Color;
use parry2d::math::Pose;
use parry2d::query;
use parry2d::shape::Ball;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Least gap between any two obstacles (walls and buttons), and between any obstacle and the
/// border. It is more than the agent's diameter, so the free space of the agent's centre is the
/// floor minus disjoint convex sets that do not touch its edge, which is connected: every button
/// is reachable from everywhere. It is also more than `2·REACH` + the agent's diameter, so at
/// most one button is ever in reach.
pub const CLEARANCE: f32 = 0.25;
/// Interior walls are this long (uniform), `WALL_THICKNESS` thick, horizontal or vertical.
pub const WALL_LENGTH: (f32, f32) = (0.3, 0.6);
/// Least gap between the agent's start and any obstacle.
const START_GAP: f32 = 0.02;
/// Placement attempts before a layout is started over.
const ATTEMPTS: usize = 200;

/// How seeded episodes of a task are generated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub kind: TaskKind,
    /// Inclusive range of the number of interior walls.
    pub min_walls: usize,
    pub max_walls: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Press `order` in sequence; `distractors` extra unpressed buttons of other colours.
    PressButtons {
        order: Vec<Color>,
        distractors: usize,
    },
    /// Press `target` among `min_others..=max_others` buttons of other colours, each
    /// independently already pressed with probability 1/2 (as on a later stage of a
    /// `PressButtons` task).
    PressOne {
        target: Color,
        min_others: usize,
        max_others: usize,
    },
}

impl std::fmt::Display for TaskSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.kind {
            TaskKind::PressButtons { order, distractors } => {
                let names: Vec<&str> = order.iter().map(|c| c.name()).collect();
                write!(f, "PressButtons({})", names.join(", "))?;
                if *distractors > 0 {
                    write!(f, " + {distractors} distractors")?;
                }
            }
            TaskKind::PressOne {
                target,
                min_others,
                max_others,
            } => write!(f, "PressOne({target}, {min_others}–{max_others} others)")?,
        }
        write!(f, ", {}–{} walls", self.min_walls, self.max_walls)
    }
}

impl TaskSpec {
    /// `order` with one distractor and 0–2 interior walls.
    pub fn press_buttons(order: Vec<Color>) -> TaskSpec {
        TaskSpec {
            kind: TaskKind::PressButtons {
                order,
                distractors: 1,
            },
            min_walls: 0,
            max_walls: 2,
        }
    }

    /// The sub-skill task: `target` among 2–4 other buttons, 0–2 interior walls.
    pub fn press_one(target: Color) -> TaskSpec {
        TaskSpec {
            kind: TaskKind::PressOne {
                target,
                min_others: 2,
                max_others: 4,
            },
            min_walls: 0,
            max_walls: 2,
        }
    }

    /// Button colours whose pressing is rewarded, in order.
    pub fn order(&self) -> Vec<Color> {
        match &self.kind {
            TaskKind::PressButtons { order, .. } => order.clone(),
            TaskKind::PressOne { target, .. } => vec![*target],
        }
    }

    /// `50·(N+1)` for `PressButtons` with N stages (200 for 3), 100 for `PressOne`.
    pub fn max_steps(&self) -> usize {
        match &self.kind {
            TaskKind::PressButtons { order, .. } => 50 * (order.len() + 1),
            TaskKind::PressOne { .. } => 100,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let order = self.order();
        for (k, c) in order.iter().enumerate() {
            if order[..k].contains(c) {
                return Err(format!("task order lists {c} twice"));
            }
        }
        let buttons = match &self.kind {
            TaskKind::PressButtons { order, distractors } => {
                if order.is_empty() {
                    return Err("task order must name at least one button".into());
                }
                order.len() + distractors
            }
            TaskKind::PressOne {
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
        if buttons > Color::ALL.len() {
            return Err(format!(
                "{buttons} buttons requested; at most {} (one per colour)",
                Color::ALL.len()
            ));
        }
        if self.min_walls > self.max_walls || self.max_walls > 3 {
            return Err(format!(
                "walls {}..={} must be an increasing range of at most 3",
                self.min_walls, self.max_walls
            ));
        }
        Ok(())
    }

    /// The seeded episode: interior walls, then buttons (the task's in order, then the
    /// others), then the agent, each placed uniformly at random, redrawn until it keeps its
    /// gaps (`CLEARANCE` between obstacles, `START_GAP` around the agent).
    pub fn generate(&self, seed: u64) -> Episode {
        self.validate().expect("invalid task spec");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let order = self.order();
        let mut others: Vec<Color> = Color::ALL
            .into_iter()
            .filter(|c| !order.contains(c))
            .collect();
        others.shuffle(&mut rng);
        let (n_others, others_pressed) = match &self.kind {
            TaskKind::PressButtons { distractors, .. } => (*distractors, false),
            TaskKind::PressOne {
                min_others,
                max_others,
                ..
            } => (rng.random_range(*min_others..=*max_others), true),
        };
        let n_walls = rng.random_range(self.min_walls..=self.max_walls);
        loop {
            if let Some(world) = place(&mut rng, n_walls, &order, &others[..n_others]) {
                let mut world = world;
                if others_pressed {
                    for b in &mut world.buttons[order.len()..] {
                        b.pressed = rng.random_bool(0.5);
                    }
                }
                return Episode::new(world, order, self.max_steps());
            }
        }
    }
}

fn gap(
    p1: &Pose,
    s1: &dyn parry2d::shape::Shape,
    p2: &Pose,
    s2: &dyn parry2d::shape::Shape,
) -> f32 {
    query::distance(p1, s1, p2, s2)
        .map(|d| d.distance)
        .unwrap_or(0.0)
}

/// One attempt at a layout; `None` when some object found no place.
fn place(rng: &mut ChaCha8Rng, n_walls: usize, order: &[Color], others: &[Color]) -> Option<World> {
    let mut world = World {
        walls: Vec::new(),
        buttons: Vec::new(),
        agent: [0.0, 0.0],
    };
    for _ in 0..n_walls {
        let wall = (0..ATTEMPTS).find_map(|_| {
            let half_len = rng.random_range(WALL_LENGTH.0..=WALL_LENGTH.1) / 2.0;
            let t = WALL_THICKNESS / 2.0;
            let (hx, hy) = if rng.random_bool(0.5) {
                (half_len, t)
            } else {
                (t, half_len)
            };
            let x = rng.random_range(CLEARANCE + hx..=ARENA - CLEARANCE - hx);
            let y = rng.random_range(CLEARANCE + hy..=ARENA - CLEARANCE - hy);
            let wall = WallBox {
                center: [x, y],
                half_extents: [hx, hy],
            };
            let (pose, cuboid) = wall.shape();
            world
                .walls
                .iter()
                .all(|w| {
                    let (p, c) = w.shape();
                    gap(&pose, &cuboid, &p, &c) >= CLEARANCE
                })
                .then_some(wall)
        })?;
        world.walls.push(wall);
    }
    let lo = CLEARANCE + BUTTON_RADIUS;
    for &color in order.iter().chain(others) {
        let pos = (0..ATTEMPTS).find_map(|_| {
            let pos = [
                rng.random_range(lo..=ARENA - lo),
                rng.random_range(lo..=ARENA - lo),
            ];
            let (pose, ball) = (Pose::translation(pos[0], pos[1]), Ball::new(BUTTON_RADIUS));
            world
                .obstacles()
                .filter(|o| !is_border(o))
                .all(|o| gap(&pose, &ball, o.pose(), o.shape()) >= CLEARANCE)
                .then_some(pos)
        })?;
        world.buttons.push(Button {
            color,
            pos,
            pressed: false,
        });
    }
    let lo = AGENT_RADIUS + START_GAP;
    world.agent = (0..ATTEMPTS).find_map(|_| {
        let pos = [
            rng.random_range(lo..=ARENA - lo),
            rng.random_range(lo..=ARENA - lo),
        ];
        let (pose, ball) = (Pose::translation(pos[0], pos[1]), agent_shape());
        world
            .obstacles()
            .all(|o| {
                let need = match o {
                    super::world::Obstacle::Button(..) => REACH + START_GAP,
                    super::world::Obstacle::Wall(..) => START_GAP,
                };
                gap(&pose, &ball, o.pose(), o.shape()) >= need
            })
            .then_some(pos)
    })?;
    Some(world)
}

/// The border walls come first among the obstacles and lie outside the floor.
fn is_border(o: &super::world::Obstacle) -> bool {
    let p = o.pose().translation;
    !(0.0..=ARENA).contains(&p.x) || !(0.0..=ARENA).contains(&p.y)
}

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

/// What a press did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PressEvent {
    /// The next button in order.
    Next,
    /// A button that was already pressed: nothing happens.
    AlreadyPressed,
    /// An unpressed button that is not next: the episode fails.
    Wrong,
}

/// One episode: a world, the button order to press, and its bookkeeping.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub world: World,
    order: Vec<Color>,
    /// Index in `world.buttons` of each target, in order.
    targets: Vec<usize>,
    progress: usize,
    steps: usize,
    max_steps: usize,
    done: bool,
    success: bool,
    /// Set when the episode ended by pressing a wrong button.
    wrong_press: bool,
}

impl Episode {
    /// An episode over an explicit world (a recorded layout, a hand-built test world).
    /// Every colour of `order` must have a button.
    pub fn new(world: World, order: Vec<Color>, max_steps: usize) -> Episode {
        let targets = order
            .iter()
            .map(|c| {
                world
                    .buttons
                    .iter()
                    .position(|b| b.color == *c)
                    .expect("every task colour has a button")
            })
            .collect();
        Episode {
            world,
            order,
            targets,
            progress: 0,
            steps: 0,
            max_steps,
            done: false,
            success: false,
            wrong_press: false,
        }
    }

    pub fn order(&self) -> &[Color] {
        &self.order
    }

    /// Index in `world.buttons` of the next button to press, if any.
    pub fn next_target(&self) -> Option<usize> {
        self.targets.get(self.progress).copied()
    }

    pub fn progress(&self) -> usize {
        self.progress
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn max_steps(&self) -> usize {
        self.max_steps
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn is_success(&self) -> bool {
        self.success
    }

    pub fn wrong_press(&self) -> bool {
        self.wrong_press
    }

    /// Steps the episode with `action = [vx, vy, press]`. A press (`press > 0`) acts first, at
    /// the position the agent observed, on the button `World::button_in_reach` names: the next
    /// button in order pays +1 (the last one ends the episode as a success), an already
    /// pressed button does nothing, any other button pays −1 and ends the episode as a
    /// failure. Then the agent moves by `[vx, vy]` (`World::move_agent`). The episode is
    /// truncated after `max_steps` steps.
    pub fn step(&mut self, action: &[f32]) -> Transition {
        assert!(!self.done, "step called on a finished episode");
        assert_eq!(action.len(), ACTION_LEN, "action is [vx, vy, press]");
        self.steps += 1;
        let mut t = Transition::default();
        if action[2] > 0.0 {
            match self.press() {
                Some(PressEvent::Next) => {
                    t.reward = 1.0;
                    if self.progress == self.targets.len() {
                        t.terminated = true;
                        self.success = true;
                    }
                }
                Some(PressEvent::Wrong) => {
                    t.reward = -1.0;
                    t.terminated = true;
                    self.wrong_press = true;
                }
                Some(PressEvent::AlreadyPressed) | None => {}
            }
        }
        if !t.terminated {
            self.world.move_agent([action[0], action[1]]);
            if self.steps >= self.max_steps {
                t.truncated = true;
            }
        }
        self.done = t.done();
        t
    }

    fn press(&mut self) -> Option<PressEvent> {
        let k = self.world.button_in_reach()?;
        if self.world.buttons[k].pressed {
            return Some(PressEvent::AlreadyPressed);
        }
        self.world.buttons[k].pressed = true;
        if self.next_target() == Some(k) {
            self.progress += 1;
            Some(PressEvent::Next)
        } else {
            Some(PressEvent::Wrong)
        }
    }

    /// Writes the observation (`OBS_LEN` values, layout in the module doc of `robot`).
    pub fn observe_into(&self, out: &mut [f32]) {
        let out = &mut out[..OBS_LEN];
        let [ax, ay] = self.world.agent;
        out[0] = ax / HALF - 1.0;
        out[1] = ay / HALF - 1.0;
        for (c, color) in Color::ALL.into_iter().enumerate() {
            let row = &mut out[2 + 4 * c..6 + 4 * c];
            match self.world.button(color) {
                Some(b) => {
                    row[0] = 1.0;
                    row[1] = (b.pos[0] - ax) / HALF;
                    row[2] = (b.pos[1] - ay) / HALF;
                    row[3] = b.pressed as u8 as f32;
                }
                None => row.fill(0.0),
            }
        }
        out[2 + 4 * Color::ALL.len()..].copy_from_slice(&self.world.range_sensors()[..RANGE_RAYS]);
    }

    pub fn observe(&self) -> Vec<f32> {
        let mut out = vec![0.0; OBS_LEN];
        self.observe_into(&mut out);
        out
    }

    /// The minimal observation `s^m`: pressed flags of the task's buttons, in task order.
    pub fn minimal_obs(&self) -> Vec<f32> {
        self.targets
            .iter()
            .map(|&k| self.world.buttons[k].pressed as u8 as f32)
            .collect()
    }

    /// Named environment-state features, see [`FEATURE_NAMES`].
    pub fn features(&self) -> Vec<f32> {
        let mut f = vec![0.0; FEATURE_NAMES.len()];
        for b in &self.world.buttons {
            f[b.color.index()] = b.pressed as u8 as f32;
        }
        f[6] = self.world.agent[0] / HALF - 1.0;
        f[7] = self.world.agent[1] / HALF - 1.0;
        f[8] = self.steps as f32 / self.max_steps as f32;
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::world::{RANGE_MAX, SKIN};

    fn hand_built() -> Episode {
        let button = |color, x, y| Button {
            color,
            pos: [x, y],
            pressed: false,
        };
        let world = World {
            walls: vec![WallBox {
                center: [1.0, 0.5],
                half_extents: [0.3, 0.025],
            }],
            buttons: vec![
                button(Color::Red, 0.5, 1.5),
                button(Color::Blue, 1.5, 1.5),
                button(Color::Yellow, 1.5, 0.3),
                button(Color::Green, 0.4, 0.4),
            ],
            agent: [1.0, 1.0],
        };
        Episode::new(world, vec![Color::Red, Color::Blue, Color::Yellow], 200)
    }

    /// Puts the agent just left of button `k` (in reach) and presses.
    fn press_at(ep: &mut Episode, k: usize) -> Transition {
        let [x, y] = ep.world.buttons[k].pos;
        ep.world.agent = [x - BUTTON_RADIUS - AGENT_RADIUS - REACH / 2.0, y];
        ep.step(&[0.0, 0.0, 1.0])
    }

    #[test]
    fn observation_of_a_hand_built_layout() {
        let ep = hand_built();
        let o = ep.observe();
        assert_eq!(o.len(), OBS_LEN);
        let expect_head = [0.0, 0.0];
        assert_eq!(&o[..2], &expect_head);
        // Colours in Color::ALL order: red, green, blue, purple, yellow, grey.
        let rows: [[f32; 4]; 6] = [
            [1.0, -0.5, 0.5, 0.0],
            [1.0, -0.6, -0.6, 0.0],
            [1.0, 0.5, 0.5, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [1.0, 0.5, -0.7, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ];
        for (c, row) in rows.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!(
                    (o[2 + 4 * c + j] - v).abs() < 1e-6,
                    "colour {c} value {j}: {o:?}"
                );
            }
        }
        // Rays: east/north/west 1 m to the border (capped); south: the wall's top face at
        // y = 0.525, 0.475 from the centre, 0.415 from the rim; diagonals: capped.
        let r = &o[26..];
        let expect = [
            1.0,
            1.0,
            1.0,
            1.0,
            1.0,
            1.0,
            (0.475 - AGENT_RADIUS) / RANGE_MAX,
            1.0,
        ];
        for (k, (a, b)) in r.iter().zip(expect).enumerate() {
            assert!((a - b).abs() < 1e-4, "ray {k}: {r:?}");
        }
        assert_eq!(ep.minimal_obs(), vec![0.0, 0.0, 0.0]);
        assert_eq!(ep.features(), vec![0.0; 9]);
    }

    #[test]
    fn presses_in_order_pay_and_the_last_one_succeeds() {
        let mut ep = hand_built();
        assert_eq!(press_at(&mut ep, 0).reward, 1.0);
        assert_eq!(ep.minimal_obs(), vec![1.0, 0.0, 0.0]);
        // Pressing a pressed button again does nothing.
        assert_eq!(press_at(&mut ep, 0), Transition::default());
        assert_eq!(press_at(&mut ep, 1).reward, 1.0);
        let last = press_at(&mut ep, 2);
        assert_eq!((last.reward, last.terminated), (1.0, true));
        assert!(ep.is_success() && ep.is_done() && !ep.wrong_press());
        let o = ep.observe();
        assert_eq!((o[5], o[13], o[21]), (1.0, 1.0, 1.0));
        assert_eq!(&ep.features()[..6], &[1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn out_of_order_or_distractor_press_fails() {
        let mut ep = hand_built();
        let t = press_at(&mut ep, 1); // blue before red
        assert_eq!((t.reward, t.terminated), (-1.0, true));
        assert!(!ep.is_success() && ep.wrong_press());
        let mut ep = hand_built();
        press_at(&mut ep, 0);
        let t = press_at(&mut ep, 3); // green: a distractor
        assert_eq!((t.reward, t.terminated), (-1.0, true));
    }

    #[test]
    fn a_press_needs_reach_and_a_positive_press_value() {
        let mut ep = hand_built();
        let [x, y] = ep.world.buttons[0].pos;
        let touching = x - BUTTON_RADIUS - AGENT_RADIUS;
        ep.world.agent = [touching - REACH - 0.005, y];
        assert_eq!(ep.step(&[0.0, 0.0, 1.0]), Transition::default());
        ep.world.agent = [touching - REACH + 0.005, y];
        assert_eq!(ep.step(&[0.0, 0.0, 0.0]), Transition::default());
        assert_eq!(ep.step(&[0.0, 0.0, f32::NAN]), Transition::default());
        assert_eq!(ep.step(&[0.0, 0.0, 0.01]).reward, 1.0);
        // The press acted before the motion: moving away in the same step still pressed.
        let mut ep = hand_built();
        ep.world.agent = [touching - REACH + 0.005, y];
        assert_eq!(ep.step(&[-1.0, 0.0, 1.0]).reward, 1.0);
        // Walking into the button touches it (a skin away) but does not press it.
        let mut ep = hand_built();
        ep.world.agent = [touching - 0.2, y];
        for _ in 0..10 {
            ep.step(&[1.0, 0.0, -1.0]);
        }
        assert!((ep.world.agent[0] - (touching - SKIN)).abs() < 1e-3);
        assert_eq!(ep.progress(), 0);
    }

    #[test]
    fn truncates_at_max_steps() {
        let mut ep = hand_built();
        for k in 1..=200 {
            let t = ep.step(&[0.3, -0.2, -1.0]);
            assert_eq!(t.truncated, k == 200);
            assert_eq!(t.reward, 0.0);
        }
        assert!(ep.is_done() && !ep.is_success());
        assert_eq!(ep.features()[8], 1.0);
    }

    #[test]
    fn layouts_are_seeded_and_keep_their_gaps() {
        let specs = [
            TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]),
            TaskSpec {
                kind: TaskKind::PressButtons {
                    order: vec![Color::Grey, Color::Purple, Color::Yellow],
                    distractors: 3,
                },
                min_walls: 2,
                max_walls: 2,
            },
            TaskSpec::press_one(Color::Yellow),
        ];
        for spec in &specs {
            assert_eq!(spec.generate(5), spec.generate(5));
            assert_ne!(spec.generate(5).world, spec.generate(6).world);
            for seed in 0..100 {
                let ep = spec.generate(seed);
                let w = &ep.world;
                assert!(w.walls.len() <= 2);
                assert!(!w.overlaps_at(w.agent), "{spec} seed {seed}");
                assert!(w.button_in_reach().is_none());
                let obstacles: Vec<_> = w.obstacles().filter(|o| !is_border(o)).collect();
                for (i, a) in obstacles.iter().enumerate() {
                    // Every obstacle keeps CLEARANCE to the border...
                    for b in w.obstacles().filter(is_border) {
                        let g = gap(a.pose(), a.shape(), b.pose(), b.shape());
                        assert!(g >= CLEARANCE - 1e-4, "{spec} seed {seed}: {g}");
                    }
                    // ...and to every other obstacle.
                    for b in &obstacles[i + 1..] {
                        let g = gap(a.pose(), a.shape(), b.pose(), b.shape());
                        assert!(g >= CLEARANCE - 1e-4, "{spec} seed {seed}: {g}");
                    }
                }
                let colors: Vec<Color> = w.buttons.iter().map(|b| b.color).collect();
                for (k, c) in colors.iter().enumerate() {
                    assert!(!colors[..k].contains(c));
                }
                assert_eq!(&colors[..ep.order().len()], ep.order());
                match &spec.kind {
                    TaskKind::PressButtons { distractors, .. } => {
                        assert_eq!(colors.len(), 3 + distractors);
                        assert!(w.buttons.iter().all(|b| !b.pressed));
                    }
                    TaskKind::PressOne { .. } => {
                        assert!((3..=5).contains(&colors.len()));
                        assert!(!w.buttons[0].pressed);
                    }
                }
            }
        }
        // Pressed others appear in PressOne (each with probability 1/2).
        let pressed: usize = (0..100)
            .map(|s| {
                specs[2]
                    .generate(s)
                    .world
                    .buttons
                    .iter()
                    .filter(|b| b.pressed)
                    .count()
            })
            .sum();
        assert!((100..200).contains(&pressed), "{pressed}");
    }

    #[test]
    fn specs_are_validated() {
        let mut spec = TaskSpec::press_buttons(vec![Color::Red, Color::Red]);
        assert!(spec.validate().unwrap_err().contains("twice"));
        spec.kind = TaskKind::PressButtons {
            order: vec![Color::Red, Color::Blue],
            distractors: 5,
        };
        assert!(spec.validate().unwrap_err().contains("at most 6"));
        let mut spec = TaskSpec::press_one(Color::Red);
        spec.max_walls = 4;
        assert!(spec.validate().is_err());
    }
}
