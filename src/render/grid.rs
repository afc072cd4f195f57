//! The grid world drawn as MiniGrid draws it (`Grid.render`, `WorldObj.render`): black tiles
//! with grey grid lines, grey walls, doors in their colours (open: a thin frame on the tile's
//! side; closed: frame, panel and handle; locked: a darkened panel with a key slot), keys and
//! balls, the agent as a red triangle pointing where it faces, and the cells its view shows
//! lightened (MiniGrid's `highlight`: the visible cells, after occlusion).

use super::draw::{
    AGENT_RED, BLACK, GREY, Tile, WHITE, circle, palette, rect, rotated, scaled, triangle,
};
use crate::env::{Cell, DoorState, World};
use image::RgbImage;
use std::collections::HashSet;

/// MiniGrid's `highlight_img` strength.
const HIGHLIGHT_ALPHA: f32 = 0.30;

/// Draws one cell's object into a tile (MiniGrid's `render` of each object).
fn draw_cell(tile: &mut Tile, cell: Cell) {
    match cell {
        Cell::Empty => {}
        Cell::Wall => tile.fill(&rect(0.0, 1.0, 0.0, 1.0), GREY),
        Cell::Door { color, state } => {
            let c = palette(color);
            match state {
                DoorState::Open => {
                    tile.fill(&rect(0.88, 1.00, 0.00, 1.00), c);
                    tile.fill(&rect(0.92, 0.96, 0.04, 0.96), BLACK);
                }
                DoorState::Locked => {
                    tile.fill(&rect(0.00, 1.00, 0.00, 1.00), c);
                    tile.fill(&rect(0.06, 0.94, 0.06, 0.94), scaled(c, 0.45));
                    tile.fill(&rect(0.52, 0.75, 0.50, 0.56), c);
                }
                DoorState::Closed => {
                    tile.fill(&rect(0.00, 1.00, 0.00, 1.00), c);
                    tile.fill(&rect(0.04, 0.96, 0.04, 0.96), BLACK);
                    tile.fill(&rect(0.08, 0.92, 0.08, 0.92), c);
                    tile.fill(&rect(0.12, 0.88, 0.12, 0.88), BLACK);
                    tile.fill(&circle(0.75, 0.50, 0.08), c);
                }
            }
        }
        Cell::Key(color) => {
            let c = palette(color);
            tile.fill(&rect(0.50, 0.63, 0.31, 0.88), c);
            tile.fill(&rect(0.38, 0.50, 0.59, 0.66), c);
            tile.fill(&rect(0.38, 0.50, 0.81, 0.88), c);
            tile.fill(&circle(0.56, 0.28, 0.190), c);
            tile.fill(&circle(0.56, 0.28, 0.064), BLACK);
        }
        Cell::Ball(color) => tile.fill(&circle(0.5, 0.5, 0.31), palette(color)),
    }
}

/// MiniGrid's agent: a red triangle pointing east, turned a quarter per direction.
pub fn draw_agent(tile: &mut Tile, dir: u8) {
    let tri = triangle((0.12, 0.19), (0.87, 0.50), (0.12, 0.81));
    let theta = 0.5 * std::f32::consts::PI * dir as f32;
    tile.fill(&rotated(tri, 0.5, 0.5, theta), AGENT_RED);
}

/// The whole grid, `cell` pixels per tile, into `out` with its top-left corner at (0, y0).
pub fn draw_world(out: &mut RgbImage, y0: u32, world: &World, cell: u32) {
    let n = world.size();
    let seen: HashSet<(usize, usize)> = world
        .visible_cells()
        .cells
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    for y in 0..n {
        for x in 0..n {
            let mut tile = Tile::new(cell);
            // Grid lines on each tile's top and left edges (`TILE_PIXELS`-relative 0.031).
            tile.fill(&rect(0.0, 0.031, 0.0, 1.0), GREY);
            tile.fill(&rect(0.0, 1.0, 0.0, 0.031), GREY);
            draw_cell(&mut tile, world.get(x, y));
            if (x, y) == world.agent_pos {
                draw_agent(&mut tile, world.agent_dir);
            }
            if seen.contains(&(x, y)) {
                tile.highlight(WHITE, HIGHLIGHT_ALPHA);
            }
            tile.blit(out, x as u32 * cell, y0 + y as u32 * cell);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;

    fn pixel_at(img: &RgbImage, cell: u32, (x, y): (usize, usize), fx: f32, fy: f32) -> [u8; 3] {
        let px = x as u32 * cell + (fx * cell as f32) as u32;
        let py = y as u32 * cell + (fy * cell as f32) as u32;
        img.get_pixel(px, py).0
    }

    #[test]
    fn doors_in_each_state_and_the_view_are_drawn_as_minigrid_draws_them() {
        let mut w = World::new(7, false);
        let door = |color, state| Cell::Door { color, state };
        w.set(3, 1, door(Color::Blue, DoorState::Closed));
        w.set(3, 3, door(Color::Purple, DoorState::Open));
        w.set(5, 5, door(Color::Yellow, DoorState::Locked));
        w.agent_pos = (1, 1);
        w.agent_dir = 0;
        let cell = 50;
        let mut img = RgbImage::new(7 * cell, 7 * cell);
        draw_world(&mut img, 0, &w, cell);
        let lit = |c: [u8; 3]| c.map(|v| (v as f32 + 0.3 * (255.0 - v as f32)) as u8);
        let visible: HashSet<(usize, usize)> = w
            .visible_cells()
            .cells
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        let shown = |p: (usize, usize), c: [u8; 3]| if visible.contains(&p) { lit(c) } else { c };
        // The closed blue door ahead of the agent is in view: frame, gap and handle lightened.
        assert!(visible.contains(&(3, 1)));
        assert_eq!(pixel_at(&img, cell, (3, 1), 0.02, 0.5), lit([0, 0, 255]));
        assert_eq!(pixel_at(&img, cell, (3, 1), 0.75, 0.5), lit([0, 0, 255]));
        assert_eq!(pixel_at(&img, cell, (3, 1), 0.5, 0.5), lit(BLACK));
        // The open purple door is a thin strip on the tile's right; the rest is floor.
        let purple = palette(Color::Purple);
        assert_eq!(
            pixel_at(&img, cell, (3, 3), 0.885, 0.5),
            shown((3, 3), purple)
        );
        assert_eq!(pixel_at(&img, cell, (3, 3), 0.5, 0.5), shown((3, 3), BLACK));
        // The locked yellow door, out of view: a darkened panel inside a yellow frame.
        assert!(!visible.contains(&(5, 5)));
        assert_eq!(pixel_at(&img, cell, (5, 5), 0.02, 0.3), [255, 255, 0]);
        assert_eq!(pixel_at(&img, cell, (5, 5), 0.3, 0.3), [114, 114, 0]);
        // Walls are grey; the wall beside the agent is in view and lightened.
        assert_eq!(pixel_at(&img, cell, (6, 6), 0.5, 0.5), GREY);
        assert_eq!(pixel_at(&img, cell, (2, 0), 0.5, 0.5), lit(GREY));
        // Floor tiles have grey lines on their top and left edges.
        assert_eq!(pixel_at(&img, cell, (4, 5), 0.0, 0.5), GREY);
        assert_eq!(pixel_at(&img, cell, (4, 5), 0.5, 0.0), GREY);
    }

    #[test]
    fn the_agent_triangle_points_its_way() {
        let cell = 30;
        for (dir, tip, tail) in [
            (0u8, (0.65, 0.5), (0.06, 0.5)),
            (1, (0.5, 0.65), (0.5, 0.06)),
            (2, (0.35, 0.5), (0.94, 0.5)),
            (3, (0.5, 0.35), (0.5, 0.94)),
        ] {
            let mut w = World::new(5, true);
            w.agent_pos = (2, 2);
            w.agent_dir = dir;
            let mut img = RgbImage::new(5 * cell, 5 * cell);
            draw_world(&mut img, 0, &w, cell);
            let red = |(fx, fy): (f32, f32)| {
                let p = pixel_at(&img, cell, (2, 2), fx, fy);
                p[0] == 255 && p[1] < 80 && p[2] < 80
            };
            assert!(red(tip), "dir {dir}: the tip side is red");
            assert!(!red(tail), "dir {dir}: behind the base is floor");
        }
    }
}
