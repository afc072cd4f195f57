//! Text rendering of a world for people (`firl env show`).

use super::grid::{Cell, Color, DoorState, World};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Charset {
    Ascii,
    Unicode,
}

/// The letter of a colour on a text grid (`firl env show`; `firl teach` writes it in capitals).
pub fn color_letter(c: Color) -> char {
    match c {
        Color::Red => 'r',
        Color::Green => 'g',
        Color::Blue => 'b',
        Color::Purple => 'p',
        Color::Yellow => 'y',
        Color::Grey => 'e',
    }
}

/// Two characters per cell: the object, then its colour letter.
fn cell_text(cell: Cell, charset: Charset) -> String {
    let (obj, color) = match (cell, charset) {
        (Cell::Empty, Charset::Ascii) => return " .".into(),
        (Cell::Empty, Charset::Unicode) => return " ·".into(),
        (Cell::Wall, Charset::Ascii) => return "##".into(),
        (Cell::Wall, Charset::Unicode) => return "██".into(),
        (Cell::Door { color, state }, _) => {
            let glyph = match (state, charset) {
                (DoorState::Open, Charset::Ascii) => '_',
                (DoorState::Closed, Charset::Ascii) => 'D',
                (DoorState::Locked, Charset::Ascii) => 'L',
                (DoorState::Open, Charset::Unicode) => '▯',
                (DoorState::Closed, Charset::Unicode) => '▮',
                (DoorState::Locked, Charset::Unicode) => '▣',
            };
            (glyph, color)
        }
        (Cell::Key(color), Charset::Ascii) => ('K', color),
        (Cell::Key(color), Charset::Unicode) => ('⚷', color),
        (Cell::Ball(color), Charset::Ascii) => ('O', color),
        (Cell::Ball(color), Charset::Unicode) => ('●', color),
    };
    format!("{obj}{}", color_letter(color))
}

/// The grid, one row per line, the agent drawn as an arrow in its facing direction.
pub fn render(world: &World, charset: Charset) -> String {
    let n = world.size();
    let arrows = match charset {
        Charset::Ascii => ['>', 'v', '<', '^'],
        Charset::Unicode => ['→', '↓', '←', '↑'],
    };
    let mut out = String::new();
    for y in 0..n {
        for x in 0..n {
            if (x, y) == world.agent_pos {
                let under = match world.get(x, y) {
                    Cell::Door { color, .. } => color_letter(color),
                    _ => ' ',
                };
                out.push(under);
                out.push(arrows[world.agent_dir as usize]);
            } else {
                out.push_str(&cell_text(world.get(x, y), charset));
            }
        }
        out.push('\n');
    }
    out
}

pub fn legend(charset: Charset) -> &'static str {
    match charset {
        Charset::Ascii => {
            "legend: ## wall, D closed door, _ open door, L locked door, K key, O ball, >v<^ agent; \
             colour letters r g b p y e(grey)"
        }
        Charset::Unicode => {
            "legend: ██ wall, ▮ closed door, ▯ open door, ▣ locked door, ⚷ key, ● ball, →↓←↑ agent; \
             colour letters r g b p y e(grey)"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_walls_doors_and_the_agent() {
        let mut w = World::new(4, true);
        w.set(
            2,
            1,
            Cell::Door {
                color: Color::Blue,
                state: DoorState::Closed,
            },
        );
        w.agent_pos = (1, 2);
        w.agent_dir = 3;
        assert_eq!(
            render(&w, Charset::Ascii),
            "########\n## .Db##\n## ^ .##\n########\n"
        );
    }
}
