//! The buttons world in the grid world's palette: the 2 m floor as eight black 25 cm tiles
//! with grey lines, grey walls (the border as a half-tile frame), buttons as discs in their
//! colours (pressed: the panel darkened as MiniGrid darkens a locked door, inside a rim of
//! its colour), the agent as MiniGrid's red triangle pointing where it last moved, and its
//! eight range-sensor rays lightened as the grid agent's view is.

use super::draw::{
    AGENT_RED, BLACK, GREY, Shape, Tile, WHITE, circle, line, palette, rect, rotated, scaled,
    triangle,
};
use crate::robot::World;
use crate::robot::world::{
    AGENT_RADIUS, ARENA, BUTTON_RADIUS, RANGE_MAX, RANGE_RAYS, WALL_THICKNESS,
};
use image::RgbImage;

/// Floor tiles per side (each 25 cm).
pub const TILES: u32 = 8;
/// The border frame, in tiles on each side.
const MARGIN_TILES: f32 = 0.5;

/// Side of the picture in pixels for `cell` pixels per 25 cm tile.
pub fn side(cell: u32) -> u32 {
    (cell as f32 * (TILES as f32 + 2.0 * MARGIN_TILES)).round() as u32
}

/// Maps world metres (y up) to the picture's unit square (y down).
struct Frame {
    margin: f32,
    span: f32,
}

impl Frame {
    fn new() -> Frame {
        let margin = MARGIN_TILES * ARENA / TILES as f32;
        Frame {
            margin,
            span: ARENA + 2.0 * margin,
        }
    }
    fn u(&self, x: f32) -> f32 {
        (x + self.margin) / self.span
    }
    fn v(&self, y: f32) -> f32 {
        (ARENA + self.margin - y) / self.span
    }
    fn len(&self, d: f32) -> f32 {
        d / self.span
    }
}

/// The arena with the agent heading `heading` radians (counter-clockwise from east), `cell`
/// pixels per tile, into `out` at (0, y0).
pub fn draw_world(out: &mut RgbImage, y0: u32, world: &World, heading: f32, cell: u32) {
    let f = Frame::new();
    let mut tile = Tile::new(side(cell));
    tile.fill(&rect(0.0, 1.0, 0.0, 1.0), GREY);
    tile.fill(&rect(f.u(0.0), f.u(ARENA), f.v(ARENA), f.v(0.0)), BLACK);
    let step = ARENA / TILES as f32;
    let line_w = 0.031 * f.len(step);
    for k in 0..TILES {
        let at = k as f32 * step;
        let (x, y) = (f.u(at), f.v(ARENA - at));
        tile.fill(&rect(x, x + line_w, f.v(ARENA), f.v(0.0)), GREY);
        tile.fill(&rect(f.u(0.0), f.u(ARENA), y, y + line_w), GREY);
    }
    for w in &world.walls {
        let (c, h) = (w.center, w.half_extents);
        tile.fill(
            &rect(
                f.u(c[0] - h[0]),
                f.u(c[0] + h[0]),
                f.v(c[1] + h[1]),
                f.v(c[1] - h[1]),
            ),
            GREY,
        );
    }
    for b in &world.buttons {
        let (cx, cy, r) = (f.u(b.pos[0]), f.v(b.pos[1]), f.len(BUTTON_RADIUS));
        let c = palette(b.color);
        tile.fill(&circle(cx, cy, r), c);
        if b.pressed {
            tile.fill(&circle(cx, cy, 0.75 * r), scaled(c, 0.45));
        } else {
            tile.fill(&circle(cx, cy, 0.80 * r), BLACK);
            tile.fill(&circle(cx, cy, 0.60 * r), c);
        }
    }
    let (ax, ay) = (f.u(world.agent[0]), f.v(world.agent[1]));
    for (k, range) in world.range_sensors().into_iter().enumerate() {
        let angle = k as f32 * std::f32::consts::TAU / RANGE_RAYS as f32;
        let reach = f.len(AGENT_RADIUS + range * RANGE_MAX);
        let ray: Shape = line(
            ax,
            ay,
            ax + reach * angle.cos(),
            ay - reach * angle.sin(),
            f.len(WALL_THICKNESS / 3.0),
        );
        tile.highlight_in(&ray, WHITE, 0.30);
    }
    // MiniGrid's triangle in a square 2.4 agent radii wide, turned to the heading (on screen
    // a counter-clockwise world angle turns the other way).
    let s = f.len(2.4 * AGENT_RADIUS);
    let p = |tx: f32, ty: f32| (ax + (tx - 0.5) * s, ay + (ty - 0.5) * s);
    let tri = triangle(p(0.12, 0.19), p(0.87, 0.50), p(0.12, 0.81));
    tile.fill(&rotated(tri, ax, ay, -heading), AGENT_RED);
    tile.blit(out, 0, y0);
}

/// The heading a velocity command points, or `previous` when it barely moves.
pub fn heading_of(action: &[f32], previous: f32) -> f32 {
    if action[0].hypot(action[1]) < 0.05 {
        previous
    } else {
        action[1].atan2(action[0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;
    use crate::robot::world::{Button, WallBox};

    #[test]
    fn buttons_walls_and_the_agent_land_where_the_world_has_them() {
        let world = World {
            walls: vec![WallBox {
                center: [1.0, 0.5],
                half_extents: [0.3, 0.025],
            }],
            buttons: vec![
                Button {
                    color: Color::Blue,
                    pos: [0.5, 1.5],
                    pressed: false,
                },
                Button {
                    color: Color::Green,
                    pos: [1.5, 1.5],
                    pressed: true,
                },
            ],
            agent: [1.0, 1.0],
        };
        let cell = 40;
        let n = side(cell);
        let mut img = RgbImage::new(n, n);
        draw_world(&mut img, 0, &world, 0.0, cell);
        // Metres to pixels: a half-tile (0.125 m) frame, then 20 px per 0.125 m.
        let px = |x: f32, y: f32| {
            let s = n as f32 / 2.25;
            img.get_pixel(((x + 0.125) * s) as u32, ((2.125 - y) * s) as u32)
                .0
        };
        assert_eq!(
            px(0.5, 1.5),
            [0, 0, 255],
            "the unpressed blue button's centre"
        );
        assert_eq!(
            px(1.5, 1.5),
            scaled([0, 255, 0], 0.45),
            "pressed green, darkened"
        );
        assert_eq!(px(1.5 + 0.9 * BUTTON_RADIUS, 1.5), [0, 255, 0], "its rim");
        assert_eq!(px(1.2, 0.5), GREY, "the interior wall");
        assert_eq!(px(-0.06, 1.0), GREY, "the border frame");
        // The agent faces east: red just east of its centre, floor behind it.
        let ahead = px(1.0 + 0.3 * AGENT_RADIUS, 1.0);
        assert!(ahead[0] == 255 && ahead[1] < 100, "{ahead:?}");
        let behind = px(1.0 - 1.3 * AGENT_RADIUS, 1.0);
        assert_ne!(behind[0], 255, "{behind:?}");
    }

    #[test]
    fn the_heading_follows_the_velocity_command() {
        assert_eq!(heading_of(&[1.0, 0.0, 0.0], 2.0), 0.0);
        assert!((heading_of(&[0.0, 1.0, 0.0], 0.0) - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert_eq!(heading_of(&[0.01, 0.0, 1.0], 2.0), 2.0);
    }
}
