//! What `firl teach` draws: the grid in MiniGrid's colours, the task, the counters, the fit's
//! progress, the status line and the keys.
//!
//! The grid is numbered: column numbers above it, row numbers on its left. A cell is four
//! columns by two rows where the terminal allows (its object on the first row, the colour's
//! letter under it, the fourth column blank so neighbouring doors stay apart) and two columns
//! by one row otherwise (object, then letter: `▮R` a closed red door). The letters are
//! `firl env show`'s, in capitals: R red, G green, B blue, P purple, Y yellow, E grey; closed,
//! open and locked doors are `▮`, `▯`, `▣` as there, so nothing on the grid is told by colour
//! alone (NO_COLOR, monochrome terminals, screen readers). The key legend reflows to the
//! terminal's width. At 80×24 the 9×9 grid has the large cells, at 60×18 the small ones; where
//! even those do not fit, the screen says how large a terminal the grid needs instead of
//! drawing part of it.

use super::app::App;
use crate::env::render::color_letter;
use crate::env::{Cell, DoorState, World};
use crate::render::draw::{palette, scaled};
use crate::render::play::Frame;
use ratatui::Frame as Screen;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Gauge, Paragraph, Widget, Wrap};
use std::collections::HashSet;

/// The legend: each key and what it does, in the order they are shown.
const KEYS: [(&str, &str); 15] = [
    ("←/→", "turn"),
    ("↑", "forward"),
    ("space", "toggle"),
    ("PgUp/p", "pick up"),
    ("PgDn/d", "drop"),
    ("Enter", "done"),
    ("k", "keep"),
    ("x", "discard"),
    ("n", "restart"),
    ("s", "save"),
    ("u", "upload"),
    ("f", "fit"),
    ("r", "replay agent"),
    ("o", "take over"),
    ("q", "quit"),
];

/// The large cells (columns, rows) and the small ones.
const LARGE: (u16, u16) = (4, 2);
const SMALL: (u16, u16) = (2, 1);
/// Columns the panel beside the grid keeps: with the large cells (its lines whole), and at
/// the least (below it the grid does not fit).
const PANEL_WIDE: u16 = 36;
const PANEL_MIN: u16 = 24;

fn rgb(c: [u8; 3]) -> Color {
    Color::Rgb(c[0], c[1], c[2])
}

const VIEW_BG: Color = Color::Rgb(60, 60, 60);
const WALL: Color = Color::Rgb(100, 100, 100);
const GUIDE: Color = Color::Rgb(140, 140, 140);

/// The grid world as coloured text, with column and row numbers.
pub struct GridView<'a> {
    pub world: &'a World,
    /// Columns and rows per cell: `LARGE` (4, 2) or `SMALL` (2, 1).
    pub cell: (u16, u16),
}

impl GridView<'_> {
    /// Columns of the row numbers (and the space after them).
    fn guide_width(n: usize) -> u16 {
        n.saturating_sub(1).max(1).ilog10() as u16 + 2
    }

    /// Columns and rows the grid of side `n` takes with cells of `cell`, numbers included.
    pub fn size(n: usize, cell: (u16, u16)) -> (u16, u16) {
        let n = n as u16;
        (Self::guide_width(n as usize) + n * cell.0, 1 + n * cell.1)
    }

    /// The rows of one cell's text, each exactly `cell.0` columns, with their style.
    fn cell_text(&self, cell: Cell, agent: Option<u8>) -> Vec<(String, Style)> {
        let large = self.cell == LARGE;
        let plain = |fg: Color| Style::default().fg(fg);
        // An object of a colour: large, its glyph over its letter (inside the door's frame
        // for a closed or locked door); small, the glyph then the letter.
        let object = |glyph: char, framed: bool, c: crate::env::Color, fg: Color| {
            let l = color_letter(c).to_ascii_uppercase();
            let bold = plain(fg).add_modifier(Modifier::BOLD);
            match (large, framed) {
                (true, true) => vec![
                    (format!("▐{glyph}▌ "), plain(fg)),
                    (format!("▐{l}▌ "), bold),
                ],
                (true, false) => vec![
                    (format!(" {glyph}  "), plain(fg)),
                    (format!(" {l}  "), bold),
                ],
                (false, _) => vec![(format!("{glyph}{l}"), bold)],
            }
        };
        let mut rows = match cell {
            Cell::Empty if large => vec![
                (" ·  ".to_string(), plain(GUIDE)),
                ("    ".to_string(), plain(GUIDE)),
            ],
            Cell::Empty => vec![("· ".to_string(), plain(GUIDE))],
            Cell::Wall => {
                let w = "░".repeat(self.cell.0 as usize);
                vec![(w, plain(Color::Rgb(130, 130, 130))); self.cell.1 as usize]
            }
            Cell::Door { color, state } => {
                let c = palette(color);
                match state {
                    DoorState::Open => object('▯', false, color, rgb(c)),
                    DoorState::Closed if large => object('█', true, color, rgb(c)),
                    DoorState::Closed => object('▮', true, color, rgb(c)),
                    DoorState::Locked => object('▣', true, color, rgb(scaled(c, 0.45))),
                }
            }
            Cell::Key(color) => object('⚷', false, color, rgb(palette(color))),
            Cell::Ball(color) => object('●', false, color, rgb(palette(color))),
        };
        if let Some(dir) = agent {
            // The agent's arrow in place of the first row's glyph; the letter of the open
            // door it may stand in stays.
            let arrow = ['▶', '▼', '◀', '▲'][dir as usize % 4];
            let red = Style::default()
                .fg(Color::Rgb(255, 0, 0))
                .add_modifier(Modifier::BOLD);
            rows[0] = if large {
                (format!(" {arrow}  "), red)
            } else {
                let under = match cell {
                    Cell::Door { color, .. } => color_letter(color).to_ascii_uppercase(),
                    _ => ' ',
                };
                (format!("{arrow}{under}"), red)
            };
        }
        rows
    }
}

impl Widget for GridView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let n = self.world.size();
        let area = area.intersection(buf.area);
        let put = |buf: &mut Buffer, x: u16, y: u16, text: &str, style: Style| {
            // Whole pieces only: the caller sized the area, so nothing is cut in the middle.
            let w = text.chars().count() as u16;
            if x + w <= area.right() && y < area.bottom() {
                buf.set_string(x, y, text, style);
            }
        };
        let guide = Self::guide_width(n);
        let (cw, ch) = self.cell;
        let numbers = Style::default().fg(GUIDE);
        for x in 0..n {
            let label = if self.cell == LARGE {
                format!("{x:^4}")
            } else {
                format!("{:<2}", x % 10)
            };
            put(buf, area.x + guide + x as u16 * cw, area.y, &label, numbers);
        }
        let seen: HashSet<(usize, usize)> = self
            .world
            .visible_cells()
            .cells
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        for y in 0..n {
            let top = area.y + 1 + y as u16 * ch;
            let label = format!("{y:>w$} ", w = guide as usize - 1);
            put(buf, area.x, top, &label, numbers);
            for x in 0..n {
                let cell = self.world.get(x, y);
                let agent = ((x, y) == self.world.agent_pos).then_some(self.world.agent_dir);
                let bg = match cell {
                    Cell::Wall => WALL,
                    _ if seen.contains(&(x, y)) => VIEW_BG,
                    _ => Color::Black,
                };
                for (r, (text, style)) in self.cell_text(cell, agent).iter().enumerate() {
                    let cx = area.x + guide + x as u16 * cw;
                    put(buf, cx, top + r as u16, text, style.bg(bg));
                }
            }
        }
    }
}

/// The cells the grid of side `n` is drawn with in `area` (a box around it, the panel beside
/// it), or none where even the small cells do not fit.
fn cell_size(n: usize, area: Rect) -> Option<(u16, u16)> {
    [(LARGE, PANEL_WIDE), (SMALL, PANEL_MIN)]
        .into_iter()
        .find(|&(cell, panel)| {
            let (w, h) = GridView::size(n, cell);
            w + 2 + panel <= area.width && h + 2 <= area.height
        })
        .map(|(cell, _)| cell)
}

/// The legend reflowed to `width`: whole items (key, then what it does) per line.
fn legend(width: u16) -> Vec<Line<'static>> {
    let key_style = Style::default().add_modifier(Modifier::BOLD);
    let mut lines = Vec::new();
    let mut spans: Vec<Span<'static>> = Vec::new();
    let mut used = 0;
    for (key, what) in KEYS {
        let item = [Span::styled(key, key_style), Span::raw(format!(" {what}"))];
        let w: usize = item.iter().map(Span::width).sum();
        if used > 0 && used + 2 + w > width as usize {
            lines.push(Line::from(std::mem::take(&mut spans)));
            used = 0;
        }
        if used > 0 {
            spans.push(Span::raw("  "));
            used += 2;
        }
        spans.extend(item);
        used += w;
    }
    lines.push(Line::from(spans));
    lines
}

/// Removes every colour from a drawn screen, for NO_COLOR: crossterm already writes no colour
/// then, but each change of colour it leaves out still resets bold and underline (it writes
/// `ESC[;m`), so the screen is handed over without any.
pub fn without_colour(buf: &mut Buffer) {
    for cell in buf.content.iter_mut() {
        cell.fg = Color::Reset;
        cell.bg = Color::Reset;
    }
}

fn order_line(order: &[crate::env::Color], progress: usize) -> Line<'static> {
    let mut spans = vec![Span::raw("Order: ")];
    for (k, c) in order.iter().enumerate() {
        let mark = if k < progress { "✓" } else { "" };
        let mut style = Style::default().fg(rgb(palette(*c)));
        if k == progress {
            style = style.add_modifier(Modifier::BOLD | Modifier::UNDERLINED);
        }
        spans.push(Span::styled(format!("{mark}{c}"), style));
        spans.push(Span::raw(" "));
    }
    Line::from(spans)
}

// Long (~130 lines): the screen laid out top to bottom in one place, so the sizes that
// decide the layout (cells, panel, legend) are read together.
pub fn draw(screen: &mut Screen<'_>, app: &App, server: &str, task: &str) {
    let area = screen.area();
    let keys = legend(area.width);
    let legend_h = (keys.len() as u16).min(area.height);
    let [top, help] =
        Layout::vertical([Constraint::Min(0), Constraint::Length(legend_h)]).areas(area);
    let help_style = Style::default().fg(Color::Gray);
    let n = app.episode.world.size();
    let Some(cell) = cell_size(n, top) else {
        // Say so rather than draw part of the grid; the keys still work, q quits.
        let (w, h) = GridView::size(n, SMALL);
        let need_w = w + 2 + PANEL_MIN;
        let need_h = h + 2 + legend(need_w).len() as u16;
        let text = format!(
            "Terminal too small for the {n}×{n} grid: it needs {need_w}×{need_h} or more \
             (this one is {}×{}). Enlarge it, or teach a smaller --size. q quits.",
            area.width, area.height
        );
        let room = area.height >= legend_h + 4;
        let message = if room { top } else { area };
        screen.render_widget(Paragraph::new(text).wrap(Wrap { trim: true }), message);
        if room {
            screen.render_widget(Paragraph::new(keys).style(help_style), help);
        }
        return;
    };
    let (grid_w, _) = GridView::size(n, cell);
    let grid_w = grid_w + 2;

    let replay: Option<&Frame> = app.replay.as_ref().map(|r| r.frame());
    let (world, title) = match (replay, &app.replay) {
        (Some(f), Some(r)) => match &f.scene {
            crate::render::play::Scene::Grid(w) => (w, format!(" Agent replay, seed {} ", r.seed)),
            crate::render::play::Scene::Buttons(..) => (&app.episode.world, String::new()),
        },
        _ => (
            &app.episode.world,
            format!(" Your episode, seed {} ", app.seed),
        ),
    };
    // The box as wide as its title where the panel can spare it.
    let title_w = title.chars().count() as u16 + 2;
    let left_w = grid_w.max(title_w.min(top.width.saturating_sub(PANEL_MIN)));
    let [left, right] =
        Layout::horizontal([Constraint::Length(left_w), Constraint::Min(0)]).areas(top);
    let block = Block::default().borders(Borders::ALL).title(title);
    let inner = block.inner(left);
    screen.render_widget(block, left);
    screen.render_widget(GridView { world, cell }, inner);

    let block = Block::default().borders(Borders::ALL).title(" firl teach ");
    let inner = block.inner(right);
    screen.render_widget(block, right);
    let [info, gauge, status] = Layout::vertical([
        Constraint::Length(10),
        Constraint::Length(1),
        Constraint::Min(1),
    ])
    .areas(inner);
    let order = app.spec.order();
    let names: Vec<&str> = order.iter().map(|c| c.name()).collect();
    let max = app.episode.max_steps().unwrap_or(0);
    let mut lines = vec![Line::from(format!("Task: open {}", names.join(" → ")))];
    match (replay, &app.replay) {
        (Some(f), Some(_)) => {
            lines.push(order_line(&order, f.progress));
            lines.push(Line::from(format!(
                "Agent: step {}/{max} · return {}",
                f.step, f.total_reward
            )));
            let last = f.note.as_ref().map_or("start".to_string(), |s| {
                format!("{} by {}", s.action, s.chooser)
            });
            lines.push(Line::from(format!("Last: {last}")));
        }
        _ => {
            lines.push(order_line(&order, app.episode.progress()));
            lines.push(Line::from(format!(
                "Episode {} · step {}/{max} · return {}",
                app.seed,
                app.episode.steps(),
                app.total_reward
            )));
            let last = app.last_action.map_or("none yet", |a| a.name());
            lines.push(Line::from(format!("Last action: {last}")));
        }
    }
    lines.push(Line::from(""));
    lines.push(Line::from(format!(
        "Kept {} · discarded {} · uploaded {}",
        app.kept.len(),
        app.discarded,
        app.uploaded
    )));
    lines.push(Line::from(format!(
        "Saved: {}",
        app.saved_to.as_deref().unwrap_or("not yet")
    )));
    lines.push(Line::from(format!("Server: {server}")));
    lines.push(Line::from(format!("Task on server: {task}")));
    let fit = match &app.fit {
        None => "Fit: none yet".to_string(),
        Some(f) if f.finished && f.controller_version > 0 => {
            format!(
                "Fit {}: {} → controller v{}",
                f.job, f.state, f.controller_version
            )
        }
        Some(f) => format!(
            "Fit {}: {} epoch {} loss {:.1e}",
            f.job, f.state, f.epoch, f.loss
        ),
    };
    lines.push(Line::from(fit));
    screen.render_widget(Paragraph::new(lines), info);
    if let Some(f) = &app.fit {
        let ratio = if f.finished {
            1.0
        } else {
            (f.epoch as f64 / f.max_epochs as f64).min(1.0)
        };
        let g = Gauge::default()
            .gauge_style(Style::default().fg(Color::Green).bg(Color::Black))
            .ratio(ratio)
            .label(format!("{:.0}%", 100.0 * ratio));
        screen.render_widget(g, gauge);
    }
    let busy = if app.busy { "… " } else { "" };
    screen.render_widget(
        Paragraph::new(format!("{busy}{}", app.status)).wrap(Wrap { trim: true }),
        status,
    );
    screen.render_widget(Paragraph::new(keys).style(help_style), help);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Color as Colour, TaskSpec};
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    /// The legend's items, each to be read whole on one line.
    const LEGEND: [&str; 15] = [
        "←/→ turn",
        "↑ forward",
        "space toggle",
        "PgUp/p pick up",
        "PgDn/d drop",
        "Enter done",
        "k keep",
        "x discard",
        "n restart",
        "s save",
        "u upload",
        "f fit",
        "r replay agent",
        "o take over",
        "q quit",
    ];

    /// Seed 3 of red → blue → yellow: three doors on one row, two of them side by side.
    fn app() -> App {
        App::new(
            TaskSpec::open_doors(vec![Colour::Red, Colour::Blue, Colour::Yellow]),
            3,
        )
    }

    /// The screen's text at `w`×`h`, a line per row, no colour (what NO_COLOR shows).
    fn screen(app: &App, w: u16, h: u16) -> Vec<String> {
        let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
        t.draw(|f| draw(f, app, "http://127.0.0.1:50051", "taught"))
            .unwrap();
        let buf = t.backend().buffer();
        (0..h)
            .map(|y| (0..w).map(|x| buf[(x, y)].symbol()).collect())
            .collect()
    }

    /// The inside of the grid's box: the text between the first two `│` of each line.
    fn grid_box(lines: &[String]) -> Vec<Vec<char>> {
        lines
            .iter()
            .filter_map(|l| l.split('│').nth(1).map(|s| s.chars().collect()))
            .collect()
    }

    /// The doors of the app's world: (x, y, colour letter).
    fn doors(app: &App) -> Vec<(usize, usize, char)> {
        let w = &app.episode.world;
        let mut out = Vec::new();
        for y in 0..w.size() {
            for x in 0..w.size() {
                if let Cell::Door { color, .. } = w.get(x, y) {
                    let letter = crate::env::render::color_letter(color).to_ascii_uppercase();
                    out.push((x, y, letter));
                }
            }
        }
        out
    }

    #[test]
    fn the_key_legend_is_whole_at_60x18_and_80x24() {
        let app = app();
        for (w, h) in [(60, 18), (80, 24)] {
            let lines = screen(&app, w, h);
            for key in LEGEND {
                assert!(
                    lines.iter().any(|l| l.contains(key)),
                    "{w}×{h}: the legend lacks {key:?}:\n{}",
                    lines.join("\n")
                );
            }
        }
    }

    #[test]
    fn doors_read_as_their_colour_letter_without_colour() {
        let app = app();
        let mut want: Vec<char> = doors(&app).iter().map(|d| d.2).collect();
        want.sort();
        assert_eq!(want, ['B', 'R', 'Y']);
        for (w, h) in [(60, 18), (80, 24)] {
            let lines = screen(&app, w, h);
            let mut shown: Vec<char> = grid_box(&lines[1..])
                .concat()
                .into_iter()
                .filter(|c| c.is_ascii_uppercase())
                .collect();
            shown.sort();
            assert_eq!(shown, want, "{w}×{h}:\n{}", lines.join("\n"));
        }
    }

    #[test]
    fn every_colour_and_door_state_has_its_own_text() {
        let mut world = World::new(8, true);
        for (x, c) in Colour::ALL.into_iter().enumerate() {
            let door = Cell::Door {
                color: c,
                state: DoorState::Closed,
            };
            world.set(x + 1, 2, door);
        }
        let states = [DoorState::Open, DoorState::Closed, DoorState::Locked];
        for (x, state) in states.into_iter().enumerate() {
            let door = Cell::Door {
                color: Colour::Red,
                state,
            };
            world.set(x + 1, 4, door);
        }
        world.agent_pos = (1, 6);
        for cell in [(4, 2), (2, 1)] {
            let area = Rect::new(0, 0, 60, 20);
            let mut buf = Buffer::empty(area);
            GridView {
                world: &world,
                cell,
            }
            .render(area, &mut buf);
            let text: Vec<Vec<char>> = (0..area.height)
                .map(|y| {
                    (0..area.width)
                        .flat_map(|x| buf[(x, y)].symbol().chars().collect::<Vec<_>>())
                        .collect()
                })
                .collect();
            let all: String = text
                .iter()
                .map(|l| l.iter().collect::<String>() + "\n")
                .collect();
            let letters: String = all.chars().filter(|c| c.is_ascii_uppercase()).collect();
            assert_eq!(letters, "RGBPYERRR", "cells {cell:?}:\n{all}");
        }
        // An open, a closed and a locked red door, each alone: three different pictures.
        for cell in [LARGE, SMALL] {
            let text: Vec<String> = [DoorState::Open, DoorState::Closed, DoorState::Locked]
                .into_iter()
                .map(|state| {
                    let mut world = World::new(5, true);
                    world.set(
                        2,
                        2,
                        Cell::Door {
                            color: Colour::Red,
                            state,
                        },
                    );
                    let area = Rect::new(0, 0, 30, 12);
                    let mut buf = Buffer::empty(area);
                    GridView {
                        world: &world,
                        cell,
                    }
                    .render(area, &mut buf);
                    buf.content.iter().map(|c| c.symbol()).collect()
                })
                .collect();
            assert!(
                text[0] != text[1] && text[1] != text[2] && text[0] != text[2],
                "cells {cell:?}: door states look alike: {text:?}"
            );
        }
    }

    #[test]
    fn each_door_sits_under_its_column_number_at_60x18_and_80x24() {
        let app = app();
        let n = app.episode.world.size();
        for (w, h) in [(60, 18), (80, 24)] {
            let lines = screen(&app, w, h);
            let all = lines.join("\n");
            let inner = grid_box(&lines[1..]);
            // The first line inside the box numbers the columns; where each number starts.
            let header: String = inner[0].iter().collect();
            let mut starts = Vec::new();
            for x in 0..n {
                let digit = char::from(b'0' + (x % 10) as u8);
                let from = starts.last().map_or(0, |s: &usize| s + 1);
                let at = inner[0][from..].iter().position(|&c| c == digit);
                let at =
                    at.unwrap_or_else(|| panic!("{w}×{h}: no column {x} in {header:?}:\n{all}"));
                starts.push(from + at);
            }
            // Each row's first line starts with its number; every row is on screen.
            let row_line = |y: usize| {
                let label = |l: &Vec<char>| {
                    let s: String = l.iter().collect();
                    s.trim_start().starts_with(&format!("{y} "))
                };
                inner[1..].iter().position(label).map(|r| r + 1)
            };
            let rows: Vec<usize> = (0..n)
                .map(|y| row_line(y).unwrap_or_else(|| panic!("{w}×{h}: no row {y}:\n{all}")))
                .collect();
            for (x, y, letter) in doors(&app) {
                let end = starts.get(x + 1).copied().unwrap_or(starts[x] + 4);
                let last = rows.get(y + 1).copied().unwrap_or(rows[y] + 2);
                let found = (rows[y]..last.min(inner.len())).any(|r| {
                    let line = &inner[r];
                    line[starts[x].min(line.len())..end.min(line.len())].contains(&letter)
                });
                assert!(
                    found,
                    "{w}×{h}: door {letter} at ({x}, {y}) is not under column {x}:\n{all}"
                );
            }
        }
    }

    #[test]
    fn a_terminal_too_small_for_the_grid_says_so_and_never_panics() {
        let app = app();
        for w in [0, 1, 8, 20, 30, 40, 50, 59, 60] {
            for h in [0, 1, 4, 8, 12, 14, 17, 18] {
                let lines = screen(&app, w, h);
                let all = lines.join("\n");
                let whole = (0..9).all(|y| {
                    grid_box(&lines).iter().any(|l| {
                        let s: String = l.iter().collect();
                        s.starts_with(&format!("{y} ")) && s.trim_end().ends_with('░')
                    })
                });
                if !whole && w >= 20 && h >= 1 {
                    assert!(all.contains("too small"), "{w}×{h}:\n{all}");
                }
            }
        }
    }
}
