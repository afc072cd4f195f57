//! `firl render`: a layout or an episode of either world drawn as PNG frames and an animated
//! GIF, in MiniGrid's visual style, with the step, the reward and who chose each action
//! written under the picture. Encoding is the `image` crate's (PNG, and GIF through `gif`).

pub mod buttons;
pub mod draw;
pub mod grid;
pub mod play;
pub mod text;

use anyhow::{Context, Result};
use draw::{BLACK, palette};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, RgbImage, RgbaImage};
use play::{Frame, Scene};
use std::path::{Path, PathBuf};
use text::Span;

/// Text lines under the picture.
const CAPTION_LINES: u32 = 3;
const TEXT: draw::Color = [230, 230, 230];
const DIM: draw::Color = [150, 150, 150];

/// Text height for `cell`-pixel tiles.
fn text_px(cell: u32) -> f32 {
    (cell as f32 * 0.42).max(10.0)
}

fn line_height(cell: u32) -> u32 {
    (text_px(cell) * 1.3).ceil() as u32
}

/// Pixel height of the caption band.
pub fn caption_height(cell: u32) -> u32 {
    CAPTION_LINES * line_height(cell) + line_height(cell) / 3
}

/// Side of the world picture (without the caption).
fn scene_side(scene: &Scene, cell: u32) -> u32 {
    match scene {
        Scene::Grid(w) => w.size() as u32 * cell,
        Scene::Buttons(..) => buttons::side(cell),
    }
}

/// One frame: the world on top, the caption under it.
pub fn draw_frame(frame: &Frame, cell: u32) -> RgbImage {
    let side = scene_side(&frame.scene, cell);
    let mut img = RgbImage::from_pixel(side, side + caption_height(cell), image::Rgb(BLACK));
    match &frame.scene {
        Scene::Grid(world) => grid::draw_world(&mut img, 0, world, cell),
        Scene::Buttons(world, heading) => buttons::draw_world(&mut img, 0, world, *heading, cell),
    }
    draw_caption(&mut img, side, frame, cell);
    img
}

fn signed(r: f32) -> String {
    if r > 0.0 {
        format!("+{r}")
    } else {
        format!("{r}")
    }
}

/// Line 1: step and action with its reward; line 2: who chose it (the player on the first
/// frame); line 3: the task order, done targets ticked, the return and the outcome.
fn draw_caption(img: &mut RgbImage, top: u32, frame: &Frame, cell: u32) {
    let (px, lh) = (text_px(cell), line_height(cell) as f32);
    let x = px * 0.4;
    let y = top as f32 + lh / 4.0;
    let steps = match frame.max_steps {
        Some(m) => format!("step {}/{m}", frame.step),
        None => format!("step {}", frame.step),
    };
    let (first, second) = match &frame.note {
        Some(n) if n.reward != 0.0 => (
            format!("{steps}  {}  reward {}", n.action, signed(n.reward)),
            n.chooser.clone(),
        ),
        Some(n) => (format!("{steps}  {}", n.action), n.chooser.clone()),
        None => (
            format!("{steps}  start"),
            format!("played by {}", frame.player),
        ),
    };
    text::draw_line(
        img,
        x,
        y,
        px,
        &[Span {
            text: &first,
            color: TEXT,
        }],
    );
    text::draw_line(
        img,
        x,
        y + lh,
        px,
        &[Span {
            text: &second,
            color: TEXT,
        }],
    );
    let mut caret = x;
    for (k, c) in frame.order.iter().enumerate() {
        let mark = if k < frame.progress { "✓" } else { "" };
        let label = format!("{mark}{c} ");
        caret = text::draw_line(
            img,
            caret,
            y + 2.0 * lh,
            px,
            &[Span {
                text: &label,
                color: palette(*c),
            }],
        );
    }
    let mut tail = format!(" return {}", frame.total_reward);
    if let Some(o) = frame.outcome {
        tail.push_str(&format!(
            "  {}",
            o.describe(matches!(frame.scene, Scene::Buttons(..)))
        ));
    }
    text::draw_line(
        img,
        caret,
        y + 2.0 * lh,
        px,
        &[Span {
            text: &tail,
            color: DIM,
        }],
    );
}

/// Where `write` put its files.
pub struct Written {
    pub frames: Vec<PathBuf>,
    pub gif: PathBuf,
    pub gif_bytes: u64,
}

/// Writes `frame-0000.png`… and `episode.gif` (each frame `delay_ms`, the last held three
/// times as long, looping) into `dir`, first removing frames of an earlier run there.
pub fn write(images: &[RgbImage], dir: &Path, delay_ms: u32) -> Result<Written> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with("frame-") && name.ends_with(".png") {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
    }
    let mut frames = Vec::with_capacity(images.len());
    for (k, img) in images.iter().enumerate() {
        let path = dir.join(format!("frame-{k:04}.png"));
        img.save_with_format(&path, image::ImageFormat::Png)
            .with_context(|| format!("writing {}", path.display()))?;
        frames.push(path);
    }
    let gif = dir.join("episode.gif");
    let file =
        std::fs::File::create(&gif).with_context(|| format!("creating {}", gif.display()))?;
    // Speed 10 of NeuQuant's 1..=30: the image crate's default quality; deterministic.
    let mut encoder = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    encoder.set_repeat(Repeat::Infinite)?;
    for (k, img) in images.iter().enumerate() {
        let hold = if k + 1 == images.len() { 3 } else { 1 };
        let rgba: RgbaImage = image::DynamicImage::ImageRgb8(img.clone()).to_rgba8();
        let delay = Delay::from_numer_denom_ms(delay_ms * hold, 1);
        encoder
            .encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))
            .with_context(|| format!("encoding {}", gif.display()))?;
    }
    drop(encoder);
    let gif_bytes = std::fs::metadata(&gif)?.len();
    Ok(Written {
        frames,
        gif,
        gif_bytes,
    })
}
