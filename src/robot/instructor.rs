//! The instructor: a scripted demonstrator for button tasks, standing in for a human with a
//! joystick. It plans a route to the next button with A* over an occupancy grid of the free
//! space (the grid is built from parry2d point distances: a cell is free when its centre keeps
//! the agent's radius plus a margin from every obstacle), follows it with a pure-pursuit
//! proportional controller and presses when the next button is in reach.
//!
//! Its actions are deliberately nobody else's: it moves `GAIN` of the way to a look-ahead point
//! on the route each step, capped at `SPEED_CAP` of the full speed, and adds seeded Gaussian
//! noise (σ = `NOISE`) to both velocity components (then clamps to [−1, 1]); the press value
//! is ±`PRESS` plus noise of σ = `NOISE / 2` (its sign never flips).

use super::ACTION_LEN;
use super::task::Episode;
use super::world::{AGENT_RADIUS, ARENA, BUTTON_RADIUS, DT, MAX_SPEED, REACH, World};
use parry2d::math::Vector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Occupancy grid cells per side (4 cm cells).
pub const GRID: usize = 50;
const CELL: f32 = ARENA / GRID as f32;
/// Extra distance planned routes keep from obstacles beyond the agent's radius.
const MARGIN: f32 = 0.015;
/// Route points this far ahead are the controller's aim.
const LOOKAHEAD: f32 = 0.15;
/// Share of the distance to the aim covered per step, and the speed cap (of `MAX_SPEED`).
pub const GAIN: f32 = 0.8;
pub const SPEED_CAP: f32 = 0.85;
/// Standard deviation of the Gaussian noise on each velocity component.
pub const NOISE: f32 = 0.15;
/// Magnitude of the press value (positive to press, negative otherwise).
pub const PRESS: f32 = 0.7;
/// A route is planned again when the agent strays this far from it.
const REPLAN_DISTANCE: f32 = 0.2;
/// Mixed into the episode seed for the noise stream.
const NOISE_SALT: u64 = 0x1a57_0c70_75e3_d1ce;

/// Free cells of the arena for the agent's centre.
pub struct Occupancy {
    free: Vec<bool>,
}

fn cell_center(i: usize) -> Vector {
    Vector::new(
        ((i % GRID) as f32 + 0.5) * CELL,
        ((i / GRID) as f32 + 0.5) * CELL,
    )
}

impl Occupancy {
    pub fn new(world: &World) -> Occupancy {
        let obstacles: Vec<_> = world.obstacles().collect();
        let free = (0..GRID * GRID)
            .map(|i| {
                let p = cell_center(i);
                obstacles.iter().all(|o| {
                    o.shape().distance_to_point(o.pose(), p, true) >= AGENT_RADIUS + MARGIN
                })
            })
            .collect();
        Occupancy { free }
    }

    pub fn is_free(&self, i: usize) -> bool {
        self.free[i]
    }

    /// The free cell nearest to `p`.
    fn nearest_free(&self, p: Vector) -> Option<usize> {
        (0..GRID * GRID).filter(|&i| self.free[i]).min_by(|&a, &b| {
            cell_center(a)
                .distance_squared(p)
                .total_cmp(&cell_center(b).distance_squared(p))
        })
    }

    /// A* (8-connected, no corner cutting) from the cell nearest `from` to any free cell whose
    /// centre is within `reach` of `goal`; the route's cell centres, start first.
    pub fn route(&self, from: Vector, goal: Vector, reach: f32) -> Option<Vec<Vector>> {
        let start = self.nearest_free(from)?;
        let h = |i: usize| (cell_center(i).distance(goal) - reach).max(0.0);
        let is_goal = |i: usize| cell_center(i).distance(goal) <= reach;
        let mut cost = vec![f32::INFINITY; GRID * GRID];
        let mut parent = vec![usize::MAX; GRID * GRID];
        let mut open = BinaryHeap::new();
        // Costs as integer micrometres so the heap orders them totally.
        let key = |c: f32| Reverse((c * 1e6) as u64);
        cost[start] = 0.0;
        open.push((key(h(start)), start));
        while let Some((_, i)) = open.pop() {
            if is_goal(i) {
                let mut route = vec![cell_center(i)];
                let mut k = i;
                while k != start {
                    k = parent[k];
                    route.push(cell_center(k));
                }
                route.reverse();
                return Some(route);
            }
            let (x, y) = ((i % GRID) as i64, (i / GRID) as i64);
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (nx, ny) = (x + dx, y + dy);
                let inside =
                    |x: i64, y: i64| (0..GRID as i64).contains(&x) && (0..GRID as i64).contains(&y);
                if !inside(nx, ny) {
                    continue;
                }
                let idx = |x: i64, y: i64| (y * GRID as i64 + x) as usize;
                let j = idx(nx, ny);
                if !self.free[j]
                    || (dx != 0 && dy != 0 && (!self.free[idx(nx, y)] || !self.free[idx(x, ny)]))
                {
                    continue;
                }
                let step = if dx != 0 && dy != 0 {
                    CELL * std::f32::consts::SQRT_2
                } else {
                    CELL
                };
                let c = cost[i] + step;
                if c < cost[j] {
                    cost[j] = c;
                    parent[j] = i;
                    open.push((key(c + h(j)), j));
                }
            }
        }
        None
    }
}

impl Occupancy {
    /// Route length (Dijkstra over the same 8-connected grid) from every free cell to the
    /// nearest cell within `reach` of `goal`; infinite where none is reachable.
    pub fn distance_field(&self, goal: Vector, reach: f32) -> Vec<f32> {
        let mut dist = vec![f32::INFINITY; GRID * GRID];
        let mut open = BinaryHeap::new();
        let key = |c: f32| Reverse((c * 1e6) as u64);
        for (i, d) in dist.iter_mut().enumerate() {
            if self.free[i] && cell_center(i).distance(goal) <= reach {
                *d = 0.0;
                open.push((key(0.0), i));
            }
        }
        while let Some((Reverse(k), i)) = open.pop() {
            if (k as f32) > dist[i] * 1e6 + 1.0 {
                continue;
            }
            let (x, y) = ((i % GRID) as i64, (i / GRID) as i64);
            for (j, step) in self.neighbours(x, y) {
                let c = dist[i] + step;
                if c < dist[j] {
                    dist[j] = c;
                    open.push((key(c), j));
                }
            }
        }
        dist
    }

    /// Free neighbours of cell `(x, y)` (no corner cutting) and the step lengths to them.
    fn neighbours(&self, x: i64, y: i64) -> impl Iterator<Item = (usize, f32)> + '_ {
        let idx = |x: i64, y: i64| (y * GRID as i64 + x) as usize;
        let inside =
            |x: i64, y: i64| (0..GRID as i64).contains(&x) && (0..GRID as i64).contains(&y);
        [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ]
        .into_iter()
        .filter_map(move |(dx, dy)| {
            let (nx, ny) = (x + dx, y + dy);
            if !inside(nx, ny) || !self.free[idx(nx, ny)] {
                return None;
            }
            if dx != 0 && dy != 0 && (!self.free[idx(nx, y)] || !self.free[idx(x, ny)]) {
                return None;
            }
            let step = if dx != 0 && dy != 0 {
                CELL * std::f32::consts::SQRT_2
            } else {
                CELL
            };
            Some((idx(nx, ny), step))
        })
    }
}

/// The route length from `pos` by a `distance_field`: the least field value plus straight
/// distance over the free cells of the 5×5 block around `pos`; `None` when none is reachable.
pub fn field_at(field: &[f32], pos: Vector) -> Option<f32> {
    let (cx, cy) = ((pos.x / CELL) as i64, (pos.y / CELL) as i64);
    let mut best = f32::INFINITY;
    for y in cy - 2..=cy + 2 {
        for x in cx - 2..=cx + 2 {
            if (0..GRID as i64).contains(&x) && (0..GRID as i64).contains(&y) {
                let i = (y * GRID as i64 + x) as usize;
                best = best.min(field[i] + cell_center(i).distance(pos));
            }
        }
    }
    best.is_finite().then_some(best)
}

/// The scripted demonstrator for one episode.
pub struct Instructor {
    occupancy: Occupancy,
    /// The route to the button it was planned for.
    route: Option<(usize, Vec<Vector>)>,
    rng: ChaCha8Rng,
    noise: Normal<f32>,
}

impl Instructor {
    /// An instructor for `episode` (its layout's occupancy grid), with its noise stream seeded
    /// by `seed` (the episode's seed, so a recording is reproducible).
    pub fn new(episode: &Episode, seed: u64) -> Instructor {
        Instructor {
            occupancy: Occupancy::new(&episode.world),
            route: None,
            rng: ChaCha8Rng::seed_from_u64(seed ^ NOISE_SALT),
            noise: Normal::new(0.0, NOISE).expect("valid deviation"),
        }
    }

    /// The noise-free command: velocity toward the route's look-ahead point, and whether to
    /// press.
    fn command(&mut self, episode: &Episode) -> ([f32; 2], bool) {
        let Some(target) = episode.next_target() else {
            return ([0.0, 0.0], false);
        };
        let world = &episode.world;
        if world.button_in_reach() == Some(target) {
            return ([0.0, 0.0], true);
        }
        let pos = Vector::new(world.agent[0], world.agent[1]);
        let button = Vector::new(world.buttons[target].pos[0], world.buttons[target].pos[1]);
        let stray = |route: &[Vector]| {
            route
                .iter()
                .map(|p| p.distance(pos))
                .fold(f32::INFINITY, f32::min)
                > REPLAN_DISTANCE
        };
        if self
            .route
            .as_ref()
            .is_none_or(|(k, route)| *k != target || stray(route))
        {
            let reach = BUTTON_RADIUS + AGENT_RADIUS + REACH;
            self.route = self
                .occupancy
                .route(pos, button, reach)
                .map(|route| (target, route));
        }
        // The aim: the last route point within the look-ahead of the route point nearest to the
        // agent; past the route's end, the button itself (the agent slides onto its rim).
        let aim = match &self.route {
            Some((_, route)) => {
                let nearest = (0..route.len())
                    .min_by(|&a, &b| {
                        route[a]
                            .distance_squared(pos)
                            .total_cmp(&route[b].distance_squared(pos))
                    })
                    .unwrap_or(0);
                if nearest + 1 >= route.len() {
                    button
                } else {
                    route[nearest..]
                        .iter()
                        .take_while(|p| p.distance(route[nearest]) <= LOOKAHEAD)
                        .last()
                        .copied()
                        .unwrap_or(button)
                }
            }
            None => button,
        };
        let mut v = (aim - pos) * (GAIN / (MAX_SPEED * DT));
        if v.length() > SPEED_CAP {
            v = v.normalize() * SPEED_CAP;
        }
        ([v.x, v.y], false)
    }

    /// The next action for `episode`: `[vx, vy, press]`.
    pub fn act(&mut self, episode: &Episode) -> [f32; ACTION_LEN] {
        let (v, press) = self.command(episode);
        let mut noisy = |x: f32| (x + self.noise.sample(&mut self.rng)).clamp(-1.0, 1.0);
        let (vx, vy) = (noisy(v[0]), noisy(v[1]));
        let p = PRESS + (self.noise.sample(&mut self.rng) / 2.0).clamp(-0.5 * PRESS, 0.3);
        [vx, vy, if press { p } else { -p }]
    }
}

/// Plays the instructor on the episode of `spec` seeded by `seed` to its end; returns the
/// final episode and the actions taken.
pub fn demonstrate(episode: Episode, seed: u64) -> (Episode, Vec<[f32; ACTION_LEN]>) {
    let mut episode = episode;
    let mut instructor = Instructor::new(&episode, seed);
    let mut actions = Vec::new();
    while !episode.is_done() {
        let a = instructor.act(&episode);
        episode.step(&a);
        actions.push(a);
    }
    (episode, actions)
}

/// A uniformly random action, for tests and baselines.
pub fn random_action(rng: &mut impl Rng) -> [f32; ACTION_LEN] {
    [
        rng.random_range(-1.0..=1.0),
        rng.random_range(-1.0..=1.0),
        rng.random_range(-1.0..=1.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;
    use crate::robot::task::{TaskKind, TaskSpec};

    #[test]
    fn solves_three_stage_tasks() {
        let spec = TaskSpec {
            kind: TaskKind::PressButtons {
                order: vec![Color::Red, Color::Green, Color::Blue],
                distractors: 2,
            },
            min_walls: 0,
            max_walls: 2,
        };
        let n = 200;
        let mut successes = 0;
        let mut lengths = 0;
        for seed in 0..n {
            let (ep, actions) = demonstrate(spec.generate(seed), seed);
            successes += ep.is_success() as usize;
            lengths += actions.len();
            assert!(!ep.wrong_press(), "seed {seed}: wrong button");
        }
        eprintln!(
            "instructor: {successes}/{n} successes, mean length {}",
            lengths / n as usize
        );
        assert!(successes * 100 >= 98 * n as usize, "{successes}/{n}");
        // Far from the limit of 200 steps.
        assert!(
            lengths / (n as usize) < 120,
            "mean length {}",
            lengths / n as usize
        );
    }

    #[test]
    fn is_reproducible_and_noisy() {
        let spec = TaskSpec::press_buttons(vec![Color::Grey, Color::Yellow, Color::Red]);
        let (a, b) = (
            demonstrate(spec.generate(3), 3).1,
            demonstrate(spec.generate(3), 3).1,
        );
        assert_eq!(a, b);
        let c = demonstrate(spec.generate(3), 4).1;
        assert_ne!(a, c, "another noise seed gives other actions");
        // Not a saturated bang-bang controller: most commands are inside the box.
        let inside = a
            .iter()
            .filter(|x| x[0].abs() < 0.99 && x[1].abs() < 0.99)
            .count();
        assert!(inside * 2 > a.len());
    }

    #[test]
    fn routes_avoid_obstacles() {
        let spec = TaskSpec {
            kind: TaskKind::PressButtons {
                order: vec![Color::Red],
                distractors: 3,
            },
            min_walls: 2,
            max_walls: 2,
        };
        for seed in 0..20 {
            let ep = spec.generate(seed);
            let occ = Occupancy::new(&ep.world);
            let b = ep.world.buttons[0].pos;
            let from = Vector::new(ep.world.agent[0], ep.world.agent[1]);
            let reach = BUTTON_RADIUS + AGENT_RADIUS + REACH;
            let route = occ
                .route(from, Vector::new(b[0], b[1]), reach)
                .expect("reachable");
            for p in &route {
                assert!(!ep.world.overlaps_at([p.x, p.y]), "seed {seed}");
            }
        }
    }
}
