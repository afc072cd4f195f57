//! The arena's geometry: walls, buttons and the agent disc, the agent's collision-resolved
//! motion (move and slide), the range sensors and the button in reach. Every geometric query
//! (shape casts, ray casts, distances, intersection tests) is a call into parry2d.

use crate::env::Color;
use parry2d::math::{Pose, Vector};
use parry2d::query::{self, Ray, RayCast, ShapeCastOptions};
use parry2d::shape::{Ball, Cuboid, Shape};
use serde::{Deserialize, Serialize};

/// Side of the square arena in metres; the floor is `[0, ARENA] × [0, ARENA]`.
pub const ARENA: f32 = 2.0;
/// Half the side: observations divide positions and offsets by it.
pub const HALF: f32 = ARENA / 2.0;
pub const AGENT_RADIUS: f32 = 0.06;
pub const BUTTON_RADIUS: f32 = 0.08;
/// A press reaches a button whose rim is at most this far from the agent's rim.
pub const REACH: f32 = 0.05;
/// Speed of a full velocity command, m/s.
pub const MAX_SPEED: f32 = 0.6;
/// Duration of one step, s.
pub const DT: f32 = 0.1;
/// Gap the motion keeps to every obstacle, so that a resting contact is never an overlap.
pub const SKIN: f32 = 1e-3;
/// Thickness of every wall (border and interior).
pub const WALL_THICKNESS: f32 = 0.05;
/// Range sensors: rays from the agent's centre in these many directions, counterclockwise from
/// +x, each reporting the free distance from the agent's rim to a wall, up to `RANGE_MAX`.
pub const RANGE_RAYS: usize = 8;
pub const RANGE_MAX: f32 = 0.5;
/// Most sliding sub-steps of one motion.
const SLIDE_ITERATIONS: usize = 4;

/// An axis-aligned wall box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WallBox {
    pub center: [f32; 2],
    pub half_extents: [f32; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Button {
    pub color: Color,
    pub pos: [f32; 2],
    pub pressed: bool,
}

/// The state of the arena: interior walls, buttons and the agent's position. The four border
/// walls are always there (outside the floor) and are not listed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub walls: Vec<WallBox>,
    pub buttons: Vec<Button>,
    pub agent: [f32; 2],
}

/// One static obstacle as parry sees it.
pub enum Obstacle {
    Wall(Pose, Cuboid),
    /// A button and its index in `World::buttons`.
    Button(Pose, Ball, usize),
}

impl Obstacle {
    pub fn pose(&self) -> &Pose {
        match self {
            Obstacle::Wall(p, _) | Obstacle::Button(p, _, _) => p,
        }
    }

    pub fn shape(&self) -> &dyn Shape {
        match self {
            Obstacle::Wall(_, s) => s,
            Obstacle::Button(_, s, _) => s,
        }
    }
}

pub fn vec2(p: [f32; 2]) -> Vector {
    Vector::new(p[0], p[1])
}

impl WallBox {
    pub fn shape(&self) -> (Pose, Cuboid) {
        (
            Pose::translation(self.center[0], self.center[1]),
            Cuboid::new(vec2(self.half_extents)),
        )
    }
}

/// The four border walls, just outside the floor.
pub fn border_walls() -> [WallBox; 4] {
    let (t, a) = (WALL_THICKNESS / 2.0, ARENA / 2.0);
    let long = a + WALL_THICKNESS;
    [
        WallBox {
            center: [-t, a],
            half_extents: [t, long],
        },
        WallBox {
            center: [ARENA + t, a],
            half_extents: [t, long],
        },
        WallBox {
            center: [a, -t],
            half_extents: [long, t],
        },
        WallBox {
            center: [a, ARENA + t],
            half_extents: [long, t],
        },
    ]
}

pub fn agent_shape() -> Ball {
    Ball::new(AGENT_RADIUS)
}

impl World {
    /// Every wall, the border first.
    pub fn all_walls(&self) -> impl Iterator<Item = WallBox> + '_ {
        border_walls().into_iter().chain(self.walls.iter().copied())
    }

    /// Every obstacle: the walls (border first), then the buttons.
    pub fn obstacles(&self) -> impl Iterator<Item = Obstacle> + '_ {
        let walls = self.all_walls().map(|w| {
            let (pose, cuboid) = w.shape();
            Obstacle::Wall(pose, cuboid)
        });
        let buttons = self.buttons.iter().enumerate().map(|(k, b)| {
            Obstacle::Button(
                Pose::translation(b.pos[0], b.pos[1]),
                Ball::new(BUTTON_RADIUS),
                k,
            )
        });
        walls.chain(buttons)
    }

    pub fn agent_pose(&self) -> Pose {
        Pose::translation(self.agent[0], self.agent[1])
    }

    /// Whether the agent disc at `pos` overlaps any obstacle (touching is not overlapping).
    pub fn overlaps_at(&self, pos: [f32; 2]) -> bool {
        let (pose, ball) = (Pose::translation(pos[0], pos[1]), agent_shape());
        self.obstacles().any(|o| {
            query::intersection_test(&pose, &ball, o.pose(), o.shape())
                .map(|i| i.intersecting)
                .unwrap_or(true)
        })
    }

    /// Smallest distance from the agent disc to any obstacle (0 when overlapping).
    pub fn clearance(&self) -> f32 {
        let (pose, ball) = (self.agent_pose(), agent_shape());
        self.obstacles()
            .map(|o| {
                query::distance(&pose, &ball, o.pose(), o.shape())
                    .map(|d| d.distance)
                    .unwrap_or(0.0)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Moves the agent by the velocity command `v` (each component clamped to [−1, 1], the
    /// vector then shortened to length ≤ 1, times `MAX_SPEED · DT`), sliding along whatever
    /// it hits: the motion is swept with parry's shape cast up to the first contact (keeping
    /// `SKIN`), the part of the rest along the contact normal is dropped, and the remainder
    /// is swept again (at most `SLIDE_ITERATIONS` times). Returns whether anything was hit.
    pub fn move_agent(&mut self, v: [f32; 2]) -> bool {
        let mut d = Vector::new(v[0].clamp(-1.0, 1.0), v[1].clamp(-1.0, 1.0));
        if !d.is_finite() {
            return false;
        }
        if d.length() > 1.0 {
            d = d.normalize();
        }
        let mut rest = d * (MAX_SPEED * DT);
        let ball = agent_shape();
        let options = ShapeCastOptions {
            max_time_of_impact: 1.0,
            target_distance: SKIN,
            stop_at_penetration: false,
            compute_impact_geometry_on_penetration: true,
        };
        let start = self.agent;
        let mut hit_any = false;
        for _ in 0..SLIDE_ITERATIONS {
            if rest.length() < 1e-7 {
                break;
            }
            let pose = self.agent_pose();
            let first = self
                .obstacles()
                .filter_map(|o| {
                    query::cast_shapes(
                        &pose,
                        rest,
                        &ball,
                        o.pose(),
                        Vector::ZERO,
                        o.shape(),
                        options,
                    )
                    .ok()
                    .flatten()
                })
                .min_by(|a, b| a.time_of_impact.total_cmp(&b.time_of_impact));
            match first {
                None => {
                    self.agent = [self.agent[0] + rest.x, self.agent[1] + rest.y];
                    break;
                }
                Some(hit) => {
                    hit_any = true;
                    let toi = hit.time_of_impact.clamp(0.0, 1.0);
                    self.agent = [self.agent[0] + rest.x * toi, self.agent[1] + rest.y * toi];
                    // normal1 is the agent's outward normal at the contact (the agent is
                    // not rotated, so its local frame is the world's).
                    let n = hit.normal1;
                    rest *= 1.0 - toi;
                    let into = rest.dot(n);
                    if into > 0.0 {
                        rest -= n * into;
                    }
                }
            }
        }
        // A guard against numerical trouble in the sweep: never end up overlapping.
        if self.overlaps_at(self.agent) {
            self.agent = start;
        }
        hit_any
    }

    /// Free distance from the agent's rim to the walls along each range ray, divided by
    /// `RANGE_MAX` and capped at 1 (buttons are not seen by the rays).
    pub fn range_sensors(&self) -> [f32; RANGE_RAYS] {
        let mut out = [1.0; RANGE_RAYS];
        let origin = vec2(self.agent);
        for (k, o) in out.iter_mut().enumerate() {
            let angle = k as f32 * std::f32::consts::TAU / RANGE_RAYS as f32;
            let ray = Ray::new(origin, Vector::new(angle.cos(), angle.sin()));
            let max = AGENT_RADIUS + RANGE_MAX;
            let toi = self
                .all_walls()
                .filter_map(|w| {
                    let (pose, cuboid) = w.shape();
                    cuboid.cast_ray(&pose, &ray, max, true)
                })
                .fold(max, f32::min);
            *o = ((toi - AGENT_RADIUS) / RANGE_MAX).clamp(0.0, 1.0);
        }
        out
    }

    /// Gap between the agent's rim and button `k`'s rim.
    pub fn gap_to_button(&self, k: usize) -> f32 {
        let b = &self.buttons[k];
        query::distance(
            &self.agent_pose(),
            &agent_shape(),
            &Pose::translation(b.pos[0], b.pos[1]),
            &Ball::new(BUTTON_RADIUS),
        )
        .map(|d| d.distance)
        .unwrap_or(f32::INFINITY)
    }

    /// The button a press reaches now: the nearest whose rim is within `REACH` of the agent's.
    pub fn button_in_reach(&self) -> Option<usize> {
        (0..self.buttons.len())
            .map(|k| (k, self.gap_to_button(k)))
            .filter(|&(_, gap)| gap <= REACH)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k)
    }

    pub fn button(&self, color: Color) -> Option<&Button> {
        self.buttons.iter().find(|b| b.color == color)
    }

    /// A text picture, `cols` characters wide (rows are half as tall, as terminal cells are):
    /// `#` walls, the colour's initial for a button (upper case when pressed), `@` the agent.
    pub fn render_text(&self, cols: usize) -> String {
        let rows = cols / 2;
        let mut out = String::new();
        for r in (0..rows).rev() {
            for c in 0..cols {
                let p = Vector::new(
                    (c as f32 + 0.5) * ARENA / cols as f32,
                    (r as f32 + 0.5) * ARENA / rows as f32,
                );
                let ch = if p.distance(vec2(self.agent)) <= AGENT_RADIUS.max(ARENA / cols as f32) {
                    '@'
                } else if let Some(b) = self
                    .buttons
                    .iter()
                    .find(|b| p.distance(vec2(b.pos)) <= BUTTON_RADIUS)
                {
                    let ch = b.color.name().chars().next().unwrap_or('?');
                    if b.pressed {
                        ch.to_ascii_uppercase()
                    } else {
                        ch
                    }
                } else if self.walls.iter().any(|w| {
                    (p.x - w.center[0]).abs() <= w.half_extents[0] + ARENA / cols as f32 / 2.0
                        && (p.y - w.center[1]).abs()
                            <= w.half_extents[1] + ARENA / rows as f32 / 2.0
                }) {
                    '#'
                } else {
                    '.'
                };
                out.push(ch);
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn world(walls: Vec<WallBox>, buttons: Vec<Button>, agent: [f32; 2]) -> World {
        World {
            walls,
            buttons,
            agent,
        }
    }

    fn button(color: Color, x: f32, y: f32) -> Button {
        Button {
            color,
            pos: [x, y],
            pressed: false,
        }
    }

    #[test]
    fn free_motion_is_speed_times_dt_and_clamped() {
        let mut w = world(vec![], vec![], [1.0, 1.0]);
        assert!(!w.move_agent([1.0, 0.0]));
        assert!((w.agent[0] - 1.06).abs() < 1e-6 && w.agent[1] == 1.0);
        // (5, 5) clamps to (1, 1) and is shortened to unit length.
        w.move_agent([5.0, 5.0]);
        let step = 0.06 / 2f32.sqrt();
        assert!((w.agent[0] - (1.06 + step)).abs() < 1e-5, "{:?}", w.agent);
        assert!((w.agent[1] - (1.0 + step)).abs() < 1e-5);
        // A NaN command does nothing.
        let before = w.agent;
        w.move_agent([f32::NAN, 0.0]);
        assert_eq!(w.agent, before);
    }

    #[test]
    fn stops_at_a_wall_and_slides_along_it() {
        // An interior wall whose left face is at x = 1.0.
        let wall = WallBox {
            center: [1.1, 1.0],
            half_extents: [0.1, 0.5],
        };
        let mut w = world(vec![wall], vec![], [0.9, 1.0]);
        // Head-on: stops with the rim a skin away from the face, y unchanged.
        assert!(w.move_agent([1.0, 0.0]));
        assert!(
            (w.agent[0] - (1.0 - AGENT_RADIUS - SKIN)).abs() < 2e-4,
            "{:?}",
            w.agent
        );
        assert!((w.agent[1] - 1.0).abs() < 1e-6);
        // Diagonal into the wall: x stays, y advances by the tangential part.
        let y0 = w.agent[1];
        for _ in 0..5 {
            w.move_agent([1.0, 1.0]);
            assert!(w.agent[0] <= 1.0 - AGENT_RADIUS, "{:?}", w.agent);
        }
        let per_step = 0.06 / 2f32.sqrt();
        assert!(
            (w.agent[1] - y0 - 5.0 * per_step).abs() < 2e-3,
            "{:?}",
            w.agent
        );
        // Past the wall's end (y > 1.5 + radius) it moves right again.
        for _ in 0..20 {
            w.move_agent([1.0, 1.0]);
        }
        assert!(w.agent[0] > 1.0, "{:?}", w.agent);
    }

    #[test]
    fn border_walls_hold_the_agent_in() {
        let mut w = world(vec![], vec![], [0.1, 0.1]);
        for _ in 0..10 {
            w.move_agent([-1.0, -0.3]);
        }
        assert!((w.agent[0] - AGENT_RADIUS).abs() < 2e-3, "{:?}", w.agent);
        assert!((w.agent[1] - AGENT_RADIUS).abs() < 2e-3, "{:?}", w.agent);
        assert!(!w.overlaps_at(w.agent));
    }

    #[test]
    fn random_actions_never_end_inside_an_obstacle() {
        let walls = vec![
            WallBox {
                center: [0.7, 1.0],
                half_extents: [0.025, 0.3],
            },
            WallBox {
                center: [1.4, 0.5],
                half_extents: [0.3, 0.025],
            },
        ];
        let buttons = vec![
            button(Color::Red, 0.5, 0.5),
            button(Color::Blue, 1.0, 1.5),
            button(Color::Grey, 1.6, 1.2),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut hits = 0;
        for episode in 0..40 {
            let mut w = world(walls.clone(), buttons.clone(), [1.0, 1.0]);
            // Long runs of one command push the agent into walls and buttons, with
            // occasional random jitter.
            let mut v = [0.0, 0.0];
            for t in 0..300 {
                if t % 15 == 0 || rng.random_bool(0.1) {
                    v = [rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)];
                }
                hits += w.move_agent(v) as usize;
                assert!(
                    !w.overlaps_at(w.agent),
                    "episode {episode} step {t}: overlap at {:?}",
                    w.agent
                );
                assert!(w.clearance() > 0.0, "episode {episode} step {t}");
                assert!((0.0..=ARENA).contains(&w.agent[0]) && (0.0..=ARENA).contains(&w.agent[1]));
            }
        }
        assert!(
            hits > 1000,
            "the run must actually push against things: {hits}"
        );
    }

    #[test]
    fn reach_is_rim_to_rim_and_picks_the_nearest() {
        let mut w = world(vec![], vec![button(Color::Red, 1.0, 1.0)], [0.0, 1.0]);
        let touching = 1.0 - BUTTON_RADIUS - AGENT_RADIUS;
        w.agent = [touching - REACH + 0.001, 1.0];
        assert_eq!(w.button_in_reach(), Some(0));
        w.agent = [touching - REACH - 0.001, 1.0];
        assert_eq!(w.button_in_reach(), None);
        // Two buttons in reach: the nearer one.
        w.buttons
            .push(button(Color::Blue, 1.0, 1.0 + 2.0 * BUTTON_RADIUS + 0.04));
        w.agent = [touching, 1.11];
        let (g0, g1) = (w.gap_to_button(0), w.gap_to_button(1));
        assert!(g0 <= REACH && g1 <= REACH && g1 < g0, "{g0} {g1}");
        assert_eq!(w.button_in_reach(), Some(1));
    }

    #[test]
    fn range_sensors_measure_rim_to_wall() {
        let w = world(vec![], vec![], [0.3, 1.0]);
        let r = w.range_sensors();
        // East: 1.7 m to the border, capped; west: 0.3 − 0.06 = 0.24 m free.
        assert!((r[0] - 1.0).abs() < 1e-6);
        assert!((r[4] - 0.24 / RANGE_MAX).abs() < 1e-4, "{r:?}");
        // South-west diagonal: the wall x = 0 at 0.3·√2 along the ray.
        let sw = (0.3 * 2f32.sqrt() - AGENT_RADIUS) / RANGE_MAX;
        assert!((r[5] - sw.min(1.0)).abs() < 1e-4, "{r:?}");
    }
}
