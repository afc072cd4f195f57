//! Text on frames: ab_glyph rasterises each glyph of the bundled DejaVu Sans (the font the
//! plots of `firl reproduce` use, its licence in assets/fonts), blended by its coverage.

use super::draw::Color;
use crate::reproduce::plots::FONT;
use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use image::{Rgb, RgbImage};

/// The bundled font (parsing only reads its table directory, so each line parses it anew).
pub fn font() -> FontRef<'static> {
    FontRef::try_from_slice(FONT).expect("the bundled DejaVu Sans parses")
}

/// One run of text in one colour.
pub struct Span<'a> {
    pub text: &'a str,
    pub color: Color,
}

/// Draws `spans` one after the other on a line whose top is at `y`, from `x`, `px` pixels
/// tall; returns the x where the line ends. Glyphs outside the image are clipped.
pub fn draw_line(img: &mut RgbImage, x: f32, y: f32, px: f32, spans: &[Span<'_>]) -> f32 {
    let font = font();
    let scaled = font.as_scaled(PxScale::from(px));
    let baseline = y + scaled.ascent();
    let mut caret = x;
    let mut previous = None;
    for span in spans {
        for ch in span.text.chars() {
            let id = scaled.glyph_id(ch);
            if let Some(p) = previous {
                caret += scaled.kern(p, id);
            }
            let glyph = id.with_scale_and_position(PxScale::from(px), point(caret, baseline));
            caret += scaled.h_advance(id);
            previous = Some(id);
            let Some(outline) = font.outline_glyph(glyph) else {
                continue; // a space
            };
            let bounds = outline.px_bounds();
            outline.draw(|gx, gy, coverage| {
                let (px_x, px_y) = (
                    bounds.min.x as i64 + gx as i64,
                    bounds.min.y as i64 + gy as i64,
                );
                if px_x < 0 || px_y < 0 || px_x >= img.width() as i64 || px_y >= img.height() as i64
                {
                    return;
                }
                let pixel = img.get_pixel_mut(px_x as u32, px_y as u32);
                let a = coverage.clamp(0.0, 1.0);
                let blended: [u8; 3] = std::array::from_fn(|k| {
                    (pixel.0[k] as f32 * (1.0 - a) + span.color[k] as f32 * a).round() as u8
                });
                *pixel = Rgb(blended);
            });
        }
    }
    caret
}

/// Width in pixels of `text` at `px`.
pub fn width(text: &str, px: f32) -> f32 {
    let font = font();
    let scaled = font.as_scaled(PxScale::from(px));
    let mut previous = None;
    let mut w = 0.0;
    for ch in text.chars() {
        let id = scaled.glyph_id(ch);
        if let Some(p) = previous {
            w += scaled.kern(p, id);
        }
        w += scaled.h_advance(id);
        previous = Some(id);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_leaves_ink_in_its_colour_and_advances() {
        let mut img = RgbImage::new(120, 20);
        let end = draw_line(
            &mut img,
            2.0,
            2.0,
            14.0,
            &[Span {
                text: "step 3",
                color: [255, 255, 0],
            }],
        );
        assert!((end - 2.0 - width("step 3", 14.0)).abs() < 1e-3);
        assert!(end > 30.0 && end < 80.0, "{end}");
        let inked = img
            .pixels()
            .filter(|p| p.0[0] > 200 && p.0[1] > 200)
            .count();
        assert!(inked > 10, "{inked} well covered pixels");
        assert!(
            img.pixels().all(|p| p.0[2] == 0),
            "only yellow ink on black"
        );
    }
}
