//! What `firl teach` draws: the grid in MiniGrid's colours (four columns and two rows per
//! cell where the terminal allows, two by one otherwise), the task, the counters, the fit's
//! progress, the status line and the keys. Fits 80×24.

use super::app::App;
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

const HELP: [&str; 2] = [
    "←/→ turn  ↑ forward  space toggle  PgUp/p pick up  PgDn/d drop  Enter done",
    "k keep  x discard  n restart  s save  u upload  f fit  r replay agent  q quit",
];

fn rgb(c: [u8; 3]) -> Color {
    Color::Rgb(c[0], c[1], c[2])
}

const VIEW_BG: Color = Color::Rgb(60, 60, 60);
const WALL: Color = Color::Rgb(100, 100, 100);

/// The grid world as coloured text.
pub struct GridView<'a> {
    pub world: &'a World,
    /// Columns and rows per cell: (4, 2) or (2, 1).
    pub cell: (u16, u16),
}

impl GridView<'_> {
    /// The text of one cell, row by row, with its foreground colour.
    fn cell_text(&self, cell: Cell, agent: Option<u8>) -> (Vec<String>, Color) {
        let wide = self.cell.0 == 4;
        let same = |s: &str| vec![s.to_string(); self.cell.1 as usize];
        let (rows, fg) = match cell {
            Cell::Empty => (same(if wide { "    " } else { "  " }), Color::White),
            Cell::Wall => (
                same(if wide { "░░░░" } else { "░░" }),
                Color::Rgb(130, 130, 130),
            ),
            Cell::Door { color, state } => {
                let c = palette(color);
                match (state, wide) {
                    (DoorState::Open, true) => (same("   ▐"), rgb(c)),
                    (DoorState::Open, false) => (same(" ▐"), rgb(c)),
                    (DoorState::Closed, true) => (vec!["█▀▀█".into(), "█▄▄█".into()], rgb(c)),
                    (DoorState::Locked, true) => {
                        (vec!["█▀▀█".into(), "█▄▄█".into()], rgb(scaled(c, 0.45)))
                    }
                    (DoorState::Closed, false) => (same("██"), rgb(c)),
                    (DoorState::Locked, false) => (same("██"), rgb(scaled(c, 0.45))),
                }
            }
            Cell::Key(color) => (
                if wide {
                    vec![" ⚷  ".into(), "    ".into()]
                } else {
                    same("⚷ ")
                },
                rgb(palette(color)),
            ),
            Cell::Ball(color) => (
                if wide {
                    vec![" ▄▄ ".into(), " ▀▀ ".into()]
                } else {
                    same("● ")
                },
                rgb(palette(color)),
            ),
        };
        match agent {
            None => (rows, fg),
            Some(dir) => {
                let arrow = ['▶', '▼', '◀', '▲'][dir as usize % 4];
                let text = if wide {
                    format!(" {arrow}{arrow} ")
                } else {
                    format!("{arrow} ")
                };
                (same(&text), Color::Rgb(255, 0, 0))
            }
        }
    }
}

impl Widget for GridView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let n = self.world.size();
        let seen: HashSet<(usize, usize)> = self
            .world
            .visible_cells()
            .cells
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        for y in 0..n {
            for x in 0..n {
                let cell = self.world.get(x, y);
                let agent = ((x, y) == self.world.agent_pos).then_some(self.world.agent_dir);
                let (rows, fg) = self.cell_text(cell, agent);
                let bg = match cell {
                    Cell::Wall => WALL,
                    _ if seen.contains(&(x, y)) => VIEW_BG,
                    _ => Color::Black,
                };
                for (r, text) in rows.iter().enumerate() {
                    let (cx, cy) = (
                        area.x + x as u16 * self.cell.0,
                        area.y + y as u16 * self.cell.1 + r as u16,
                    );
                    if cx + self.cell.0 <= area.right() && cy < area.bottom() {
                        buf.set_string(cx, cy, text, Style::default().fg(fg).bg(bg));
                    }
                }
            }
        }
    }
}

/// The cell size that fits `n` cells in `area` (inside a border).
fn cell_size(n: usize, area: Rect) -> (u16, u16) {
    let n = n as u16;
    if n * 4 + 2 <= area.width / 2 + 2 && n * 2 + 2 <= area.height {
        (4, 2)
    } else {
        (2, 1)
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

pub fn draw(screen: &mut Screen<'_>, app: &App, server: &str, task: &str) {
    let [top, help] =
        Layout::vertical([Constraint::Min(10), Constraint::Length(2)]).areas(screen.area());
    let n = app.episode.world.size();
    let cell = cell_size(n, top);
    let grid_w = n as u16 * cell.0 + 2;
    let [left, right] =
        Layout::horizontal([Constraint::Length(grid_w), Constraint::Min(20)]).areas(top);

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
    let help_lines: Vec<Line> = HELP.iter().map(|h| Line::from(*h)).collect();
    screen.render_widget(
        Paragraph::new(help_lines).style(Style::default().fg(Color::Gray)),
        help,
    );
}
