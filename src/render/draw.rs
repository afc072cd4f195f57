//! MiniGrid's way of drawing (`minigrid/utils/rendering.py`): a shape is a predicate on
//! coordinates in [0, 1]² of its tile, every pixel whose centre satisfies it takes the
//! colour, and a tile drawn at three times its size is averaged down (its anti-aliasing).

use image::{Rgb, RgbImage};

/// MiniGrid's supersampling factor (`subdivs` in `Grid.render_tile`).
pub const SUBDIVS: u32 = 3;

pub type Color = [u8; 3];

pub const BLACK: Color = [0, 0, 0];
/// MiniGrid's `COLORS["grey"]`: walls and grid lines.
pub const GREY: Color = [100, 100, 100];
pub const WHITE: Color = [255, 255, 255];
/// The agent's triangle.
pub const AGENT_RED: Color = [255, 0, 0];

/// MiniGrid's `COLORS` for a world colour.
pub fn palette(c: crate::env::Color) -> Color {
    use crate::env::Color::*;
    match c {
        Red => [255, 0, 0],
        Green => [0, 255, 0],
        Blue => [0, 0, 255],
        Purple => [112, 39, 195],
        Yellow => [255, 255, 0],
        Grey => [100, 100, 100],
    }
}

/// `factor · colour`, as MiniGrid darkens a locked door's panel (0.45).
pub fn scaled(c: Color, factor: f32) -> Color {
    c.map(|v| (v as f32 * factor) as u8)
}

/// `img + alpha · (color − img)`, clipped and truncated as MiniGrid's uint8 arrays are.
fn blend(p: Color, color: Color, alpha: f32) -> Color {
    std::array::from_fn(|k| {
        (p[k] as f32 + alpha * (color[k] as f32 - p[k] as f32)).clamp(0.0, 255.0) as u8
    })
}

/// A shape: does the point (x, y) of the unit square belong to it?
pub type Shape = Box<dyn Fn(f32, f32) -> bool>;

/// `point_in_rect(xmin, xmax, ymin, ymax)`.
pub fn rect(xmin: f32, xmax: f32, ymin: f32, ymax: f32) -> Shape {
    Box::new(move |x, y| x >= xmin && x <= xmax && y >= ymin && y <= ymax)
}

/// `point_in_circle(cx, cy, r)`.
pub fn circle(cx: f32, cy: f32, r: f32) -> Shape {
    Box::new(move |x, y| (x - cx).powi(2) + (y - cy).powi(2) <= r * r)
}

/// `point_in_line(x0, y0, x1, y1, r)`: within `r` of the segment.
pub fn line(x0: f32, y0: f32, x1: f32, y1: f32, r: f32) -> Shape {
    Box::new(move |x, y| {
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((x - x0) * dx + (y - y0) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (px, py) = (x0 + t * dx, y0 + t * dy);
        (x - px).powi(2) + (y - py).powi(2) <= r * r
    })
}

/// `point_in_triangle(a, b, c)` (barycentric, as MiniGrid computes it).
pub fn triangle(a: (f32, f32), b: (f32, f32), c: (f32, f32)) -> Shape {
    Box::new(move |x, y| {
        let v0 = (c.0 - a.0, c.1 - a.1);
        let v1 = (b.0 - a.0, b.1 - a.1);
        let v2 = (x - a.0, y - a.1);
        let dot = |p: (f32, f32), q: (f32, f32)| p.0 * q.0 + p.1 * q.1;
        let (d00, d01, d02) = (dot(v0, v0), dot(v0, v1), dot(v0, v2));
        let (d11, d12) = (dot(v1, v1), dot(v1, v2));
        let inv = 1.0 / (d00 * d11 - d01 * d01);
        let u = (d11 * d02 - d01 * d12) * inv;
        let v = (d00 * d12 - d01 * d02) * inv;
        u >= 0.0 && v >= 0.0 && u + v < 1.0
    })
}

/// `rotate_fn(shape, cx, cy, theta)`: the shape turned by `theta` radians about (cx, cy)
/// (clockwise on screen, y pointing down, as MiniGrid's directions turn).
pub fn rotated(shape: Shape, cx: f32, cy: f32, theta: f32) -> Shape {
    let (s, c) = (-theta).sin_cos();
    Box::new(move |x, y| {
        let (x, y) = (x - cx, y - cy);
        shape(cx + x * c - y * s, cy + y * c + x * s)
    })
}

/// A tile (or any region) being drawn at `SUBDIVS` times its final size.
pub struct Tile {
    size: u32,
    pixels: Vec<Color>,
}

impl Tile {
    /// A black tile of `width` final pixels square.
    pub fn new(width: u32) -> Tile {
        let size = width * SUBDIVS;
        Tile {
            size,
            pixels: vec![BLACK; (size * size) as usize],
        }
    }

    /// `fill_coords`: every pixel whose centre lies in `shape` takes `color`.
    pub fn fill(&mut self, shape: &Shape, color: Color) {
        let n = self.size as f32;
        for y in 0..self.size {
            let yf = (y as f32 + 0.5) / n;
            for x in 0..self.size {
                if shape((x as f32 + 0.5) / n, yf) {
                    self.pixels[(y * self.size + x) as usize] = color;
                }
            }
        }
    }

    /// `highlight_img`: every pixel blended toward `color` by `alpha`.
    pub fn highlight(&mut self, color: Color, alpha: f32) {
        for p in &mut self.pixels {
            *p = blend(*p, color, alpha);
        }
    }

    /// [`Tile::highlight`] only inside `shape` (the buttons world's range-sensor rays).
    pub fn highlight_in(&mut self, shape: &Shape, color: Color, alpha: f32) {
        let n = self.size as f32;
        for y in 0..self.size {
            let yf = (y as f32 + 0.5) / n;
            for x in 0..self.size {
                if shape((x as f32 + 0.5) / n, yf) {
                    let p = &mut self.pixels[(y * self.size + x) as usize];
                    *p = blend(*p, color, alpha);
                }
            }
        }
    }

    /// `downsample`: each `SUBDIVS`² block averaged into one pixel of `out` at (x0, y0).
    pub fn blit(&self, out: &mut RgbImage, x0: u32, y0: u32) {
        let width = self.size / SUBDIVS;
        let block = SUBDIVS * SUBDIVS;
        for ty in 0..width {
            for tx in 0..width {
                let mut sum = [0u32; 3];
                for dy in 0..SUBDIVS {
                    for dx in 0..SUBDIVS {
                        let p = self.pixels
                            [((ty * SUBDIVS + dy) * self.size + tx * SUBDIVS + dx) as usize];
                        for k in 0..3 {
                            sum[k] += p[k] as u32;
                        }
                    }
                }
                let avg = sum.map(|s| ((s + block / 2) / block) as u8);
                if x0 + tx < out.width() && y0 + ty < out.height() {
                    out.put_pixel(x0 + tx, y0 + ty, Rgb(avg));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_filled_tile_downsamples_to_its_colour_and_a_half_cover_to_the_mean() {
        let mut t = Tile::new(2);
        t.fill(&rect(0.0, 1.0, 0.0, 1.0), [90, 30, 255]);
        let mut out = RgbImage::new(2, 2);
        t.blit(&mut out, 0, 0);
        assert_eq!(out.get_pixel(1, 1).0, [90, 30, 255]);

        // A 1-px-wide tile at 3× has three columns: the left one red, so the mean is 1/3 red.
        let mut t = Tile::new(1);
        t.fill(&rect(0.0, 0.34, 0.0, 1.0), [255, 0, 0]);
        let mut out = RgbImage::new(1, 1);
        t.blit(&mut out, 0, 0);
        assert_eq!(out.get_pixel(0, 0).0, [85, 0, 0]);
    }

    #[test]
    fn the_agent_triangle_turns_clockwise_with_its_direction() {
        // MiniGrid's agent: tip at (0.87, 0.5) facing east; a quarter turn points it south.
        let east = triangle((0.12, 0.19), (0.87, 0.50), (0.12, 0.81));
        assert!(east(0.8, 0.5) && !east(0.5, 0.8));
        let south = rotated(
            triangle((0.12, 0.19), (0.87, 0.50), (0.12, 0.81)),
            0.5,
            0.5,
            std::f32::consts::FRAC_PI_2,
        );
        assert!(south(0.5, 0.8) && !south(0.8, 0.5) && !south(0.5, 0.05));
    }

    #[test]
    fn highlight_blends_toward_white() {
        let mut t = Tile::new(1);
        t.highlight(WHITE, 0.3);
        let mut out = RgbImage::new(1, 1);
        t.blit(&mut out, 0, 0);
        assert_eq!(out.get_pixel(0, 0).0, [76, 76, 76]);
    }
}
