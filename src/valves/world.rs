//! The valves world's layouts, tasks and episodes (see the module doc of [`super`]).

use super::{
    ACTION_HIGH, ACTION_LEN, ACTION_LOW, BORDER, DT, MIN_SPACING, OBS_LEN, REACH, SIDE,
    START_CLEARANCE, STEPS_PER_STAGE, VALVES,
};
use crate::env::Color;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Where the agent starts and where the four valves stand (in `VALVES` order), in units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub agent: [f32; 2],
    pub valves: [[f32; 2]; 4],
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl Layout {
    /// The layout of `seed` (ChaCha8, rejection sampling): valves at least `BORDER` from the
    /// walls and `MIN_SPACING` apart, the agent anywhere at least `START_CLEARANCE` from
    /// every valve.
    pub fn generate(seed: u64) -> Layout {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut valves: Vec<[f32; 2]> = Vec::with_capacity(VALVES.len());
        while valves.len() < VALVES.len() {
            let p = [
                rng.random_range(BORDER..SIDE - BORDER),
                rng.random_range(BORDER..SIDE - BORDER),
            ];
            if valves.iter().all(|&v| distance(v, p) >= MIN_SPACING) {
                valves.push(p);
            }
        }
        let agent = loop {
            let p = [rng.random_range(0.0..SIDE), rng.random_range(0.0..SIDE)];
            if valves.iter().all(|&v| distance(v, p) >= START_CLEARANCE) {
                break p;
            }
        };
        Layout {
            agent,
            valves: [valves[0], valves[1], valves[2], valves[3]],
        }
    }
}

/// The observation of the agent at `agent` with these valves turned (module doc of
/// [`super`]): per valve in `VALVES` order `[dx/10, dy/10, turned]`, then `x/10, y/10`.
pub fn observation(layout: &Layout, agent: [f32; 2], turned: [bool; 4], row: &mut [f32]) {
    assert_eq!(row.len(), OBS_LEN);
    for (v, chunk) in row[..3 * VALVES.len()].chunks_exact_mut(3).enumerate() {
        let p = layout.valves[v];
        chunk[0] = (p[0] - agent[0]) / SIDE;
        chunk[1] = (p[1] - agent[1]) / SIDE;
        chunk[2] = turned[v] as u8 as f32;
    }
    row[3 * VALVES.len()] = agent[0] / SIDE;
    row[3 * VALVES.len() + 1] = agent[1] / SIDE;
}

/// The index of `color` in `VALVES` (panics for a colour the world has no valve of).
pub fn valve_index(color: Color) -> usize {
    VALVES
        .iter()
        .position(|&c| c == color)
        .unwrap_or_else(|| panic!("the valves world has no {color} valve"))
}

/// `TurnValves(order)`: turn these valves in this order (one valve: a skill's task).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub order: Vec<Color>,
}

impl TaskSpec {
    pub fn turn_valves(order: Vec<Color>) -> TaskSpec {
        let spec = TaskSpec { order };
        spec.validate().expect("a valid valves task");
        spec
    }

    /// At least one valve, each one the world has, none twice.
    pub fn validate(&self) -> Result<(), String> {
        if self.order.is_empty() {
            return Err("a task turns at least one valve".into());
        }
        for (k, c) in self.order.iter().enumerate() {
            if !VALVES.contains(c) {
                return Err(format!("the valves world has no {c} valve"));
            }
            if self.order[..k].contains(c) {
                return Err(format!("{c} appears twice in the order"));
            }
        }
        Ok(())
    }

    pub fn turn_one(color: Color) -> TaskSpec {
        TaskSpec::turn_valves(vec![color])
    }

    /// `STEPS_PER_STAGE · (N + 1)` for N valves.
    pub fn max_steps(&self) -> usize {
        STEPS_PER_STAGE * (self.order.len() + 1)
    }

    /// The episode on the layout of `seed`.
    pub fn generate(&self, seed: u64) -> Episode {
        Episode::new(self, Layout::generate(seed))
    }
}

/// How an episode stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    Running,
    Success,
    /// An unturned valve other than the next one was turned.
    WrongValve,
    Timeout,
}

/// One episode of a task.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub layout: Layout,
    agent: [f32; 2],
    turned: [bool; 4],
    /// The task's valves as indices into `VALVES`.
    order: Vec<usize>,
    next: usize,
    steps: usize,
    max_steps: usize,
    outcome: Outcome,
}

impl Episode {
    pub fn new(spec: &TaskSpec, layout: Layout) -> Episode {
        Episode {
            agent: layout.agent,
            layout,
            turned: [false; 4],
            order: spec.order.iter().map(|&c| valve_index(c)).collect(),
            next: 0,
            steps: 0,
            max_steps: spec.max_steps(),
            outcome: Outcome::Running,
        }
    }

    pub fn agent(&self) -> [f32; 2] {
        self.agent
    }

    pub fn turned(&self) -> [bool; 4] {
        self.turned
    }

    /// The next valve to turn (its index into `VALVES`), or `None` once all are.
    pub fn target(&self) -> Option<usize> {
        self.order.get(self.next).copied()
    }

    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    pub fn is_done(&self) -> bool {
        self.outcome != Outcome::Running
    }

    pub fn is_success(&self) -> bool {
        self.outcome == Outcome::Success
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The observation (module doc): per valve `[dx/10, dy/10, turned]`, then `x/10, y/10`.
    pub fn observe_into(&self, row: &mut [f32]) {
        observation(&self.layout, self.agent, self.turned, row);
    }

    pub fn observe(&self) -> Vec<f32> {
        let mut row = vec![0.0; OBS_LEN];
        self.observe_into(&mut row);
        row
    }

    /// `s^m`: the turned flags of the task's valves, in task order.
    pub fn minimal_obs(&self) -> Vec<f32> {
        self.order
            .iter()
            .map(|&v| self.turned[v] as u8 as f32)
            .collect()
    }

    /// The valve whose centre is within `REACH` of the agent, if any (the layout's spacing
    /// leaves at most one).
    pub fn valve_in_reach(&self) -> Option<usize> {
        (0..VALVES.len()).find(|&v| distance(self.layout.valves[v], self.agent) <= REACH)
    }

    /// One step: the action clipped to the box (NaN as 0); a positive twist turns the valve
    /// in reach (at the observed position), then the agent moves `v · DT` (clamped to the
    /// square). Returns the reward.
    pub fn step(&mut self, action: &[f32]) -> f32 {
        assert_eq!(action.len(), ACTION_LEN);
        assert!(!self.is_done(), "stepping a finished episode");
        let a = clip_action(action);
        let mut reward = 0.0;
        if a[2] > 0.0
            && let Some(v) = self.valve_in_reach()
            && !self.turned[v]
        {
            self.turned[v] = true;
            if Some(v) == self.target() {
                reward = 1.0;
                self.next += 1;
                if self.next == self.order.len() {
                    self.outcome = Outcome::Success;
                }
            } else {
                reward = -1.0;
                self.outcome = Outcome::WrongValve;
            }
        }
        for (p, v) in self.agent.iter_mut().zip(&a) {
            *p = (*p + v * DT).clamp(0.0, SIDE);
        }
        self.steps += 1;
        if self.outcome == Outcome::Running && self.steps >= self.max_steps {
            self.outcome = Outcome::Timeout;
        }
        reward
    }
}

/// An action as the world executes it: each value within the box, NaN as 0.
pub fn clip_action(action: &[f32]) -> Vec<f32> {
    action
        .iter()
        .zip(ACTION_LOW.iter().zip(&ACTION_HIGH))
        .map(|(&x, (&l, &h))| if x.is_nan() { 0.0 } else { x.clamp(l, h) })
        .collect()
}

impl std::fmt::Display for TaskSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = self.order.iter().map(|c| c.name()).collect();
        write!(f, "TurnValves({})", names.join(","))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_keep_their_spacing_and_are_seeded() {
        for seed in 0..200 {
            let l = Layout::generate(seed);
            assert_eq!(l, Layout::generate(seed));
            for (i, &v) in l.valves.iter().enumerate() {
                assert!(v.iter().all(|x| (BORDER..=SIDE - BORDER).contains(x)));
                assert!(distance(v, l.agent) >= START_CLEARANCE);
                for &w in &l.valves[..i] {
                    assert!(distance(v, w) >= MIN_SPACING);
                }
            }
        }
        assert_ne!(Layout::generate(1), Layout::generate(2));
    }

    #[test]
    fn turning_in_order_pays_and_a_wrong_valve_fails() {
        let spec = TaskSpec::turn_valves(vec![Color::Green, Color::Red]);
        let mut ep = spec.generate(5);
        let green = ep.layout.valves[valve_index(Color::Green)];
        let red = ep.layout.valves[valve_index(Color::Red)];
        // Twisting far from every valve does nothing.
        assert_eq!(ep.step(&[0.0, 0.0, 1.0]), 0.0);
        ep.agent = green;
        assert_eq!(ep.minimal_obs(), vec![0.0, 0.0]);
        assert_eq!(ep.step(&[5.0, -5.0, 0.3]), 1.0);
        assert_eq!(ep.minimal_obs(), vec![1.0, 0.0]);
        // The action was clipped: 2 units/s for one step.
        assert!((ep.agent()[0] - (green[0] + 2.0 * DT).min(SIDE)).abs() < 1e-6);
        ep.agent = green;
        assert_eq!(ep.step(&[0.0, 0.0, 1.0]), 0.0, "an already turned valve");
        ep.agent = red;
        assert_eq!(ep.step(&[0.0, 0.0, -0.5]), 0.0, "no twist");
        assert_eq!(ep.step(&[0.0, 0.0, 1.0]), 1.0);
        assert!(ep.is_success());
        let mut ep = spec.generate(5);
        ep.agent = ep.layout.valves[valve_index(Color::Blue)];
        assert_eq!(ep.step(&[0.0, 0.0, 1.0]), -1.0);
        assert_eq!(ep.outcome(), Outcome::WrongValve);
    }

    #[test]
    fn observations_follow_the_documented_layout() {
        let ep = TaskSpec::turn_one(Color::Blue).generate(3);
        let row = ep.observe();
        let (a, l) = (ep.agent(), &ep.layout);
        for v in 0..4 {
            assert_eq!(row[3 * v], (l.valves[v][0] - a[0]) / SIDE);
            assert_eq!(row[3 * v + 1], (l.valves[v][1] - a[1]) / SIDE);
            assert_eq!(row[3 * v + 2], 0.0);
        }
        assert_eq!(&row[12..], &[a[0] / SIDE, a[1] / SIDE]);
        let mut ep = ep;
        while !ep.is_done() {
            ep.step(&[0.0, 0.0, -1.0]);
        }
        assert_eq!((ep.outcome(), ep.steps()), (Outcome::Timeout, 120));
    }
}
