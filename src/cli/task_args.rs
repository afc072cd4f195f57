//! The task-selection flags, one spelling for every command and world: `--order` (stages in
//! sequence), `--one-door` (one target among others: the task a single skill solves),
//! `--distractors`, and each world's own layout settings (`--size`, `--see-through-walls` in
//! the grid world; `--min-walls`, `--max-walls` in the buttons world).

use crate::env::{self, Color, TaskKind};
use crate::robot;
use anyhow::{Result, bail};
use clap::Args;

/// The grid world's default order.
pub const GRID_ORDER: [Color; 3] = [Color::Red, Color::Blue, Color::Yellow];
/// The buttons world's default order.
pub const BUTTONS_ORDER: [Color; 3] = [Color::Red, Color::Green, Color::Blue];

/// Which task: stages in order (`--order red,blue,yellow`: OpenDoors, PressButtons) or one
/// target (`--one-door red`: OpenOneDoor, PressOne).
#[derive(Args, Debug, Clone, Default)]
pub struct TaskArgs {
    /// Colours to open (grid world) or press (buttons world) in order [default:
    /// red,blue,yellow; buttons world: red,green,blue].
    #[arg(long, value_delimiter = ',', conflicts_with = "one_door")]
    pub order: Option<Vec<Color>>,
    /// One target colour among 2–5 doors (2–4 buttons) of other colours (OpenOneDoor,
    /// PressOne): the task a single skill solves.
    #[arg(long, alias = "one", value_name = "COLOR")]
    pub one_door: Option<Color>,
    /// Extra doors (buttons) of other colours; opening (pressing) one fails the episode
    /// [default: 0 doors, 1 button].
    #[arg(long)]
    pub distractors: Option<usize>,
    /// Grid side including walls, 9 = a 7×7 room (grid world) [default: 9].
    #[arg(long)]
    pub size: Option<usize>,
    /// MiniGrid's see_through_walls (grid world; default false: closed doors and walls
    /// occlude the view).
    #[arg(long)]
    pub see_through_walls: bool,
    /// Fewest interior walls (buttons world) [default: 0].
    #[arg(long)]
    pub min_walls: Option<usize>,
    /// Most interior walls (buttons world) [default: 2].
    #[arg(long)]
    pub max_walls: Option<usize>,
}

impl TaskArgs {
    /// `--order`, or `default`.
    pub fn order_or(&self, default: &[Color]) -> Vec<Color> {
        self.order.clone().unwrap_or_else(|| default.to_vec())
    }

    /// The grid world's task; the buttons world's flags are refused.
    pub fn grid(&self) -> Result<env::TaskSpec> {
        if self.min_walls.is_some() || self.max_walls.is_some() {
            bail!("--min-walls, --max-walls: the buttons world's (this is the grid world)");
        }
        let mut spec = match self.one_door {
            Some(color) => env::TaskSpec::open_one_door(color),
            None => env::TaskSpec::open_doors(self.order_or(&GRID_ORDER)),
        };
        match (&mut spec.kind, self.distractors) {
            (TaskKind::OpenDoors { distractors, .. }, Some(d)) => *distractors = d,
            (TaskKind::OpenOneDoor { .. }, Some(_)) => {
                bail!("--distractors: with --order (--one-door places 2–5 other doors)")
            }
            _ => {}
        }
        spec.size = self.size.unwrap_or(spec.size);
        spec.see_through_walls = self.see_through_walls;
        spec.validate().map_err(anyhow::Error::msg)?;
        Ok(spec)
    }

    /// The buttons world's task; the grid world's flags are refused.
    pub fn buttons(&self) -> Result<robot::TaskSpec> {
        if self.size.is_some() || self.see_through_walls {
            bail!("--size, --see-through-walls: the grid world's (this is the buttons world)");
        }
        let mut spec = match self.one_door {
            Some(color) => robot::TaskSpec::press_one(color),
            None => robot::TaskSpec::press_buttons(self.order_or(&BUTTONS_ORDER)),
        };
        match (&mut spec.kind, self.distractors) {
            (robot::TaskKind::PressButtons { distractors, .. }, Some(d)) => *distractors = d,
            (robot::TaskKind::PressOne { .. }, Some(_)) => {
                bail!("--distractors: with --order (--one-door places 2–4 other buttons)")
            }
            _ => {}
        }
        spec.min_walls = self.min_walls.unwrap_or(spec.min_walls);
        spec.max_walls = self.max_walls.unwrap_or(spec.max_walls);
        spec.validate().map_err(anyhow::Error::msg)?;
        Ok(spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> TaskArgs {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            task: TaskArgs,
        }
        use clap::Parser;
        Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied()))
            .unwrap()
            .task
    }

    #[test]
    fn one_set_of_flags_makes_either_worlds_task() {
        let none = parse(&[]);
        assert_eq!(
            none.grid().unwrap(),
            env::TaskSpec::open_doors(GRID_ORDER.to_vec())
        );
        assert_eq!(
            none.buttons().unwrap(),
            robot::TaskSpec::press_buttons(BUTTONS_ORDER.to_vec())
        );
        let two = parse(&["--order", "blue,green", "--distractors", "2"]);
        assert_eq!(two.grid().unwrap().order(), [Color::Blue, Color::Green]);
        assert_eq!(
            two.buttons().unwrap().kind,
            robot::TaskKind::PressButtons {
                order: vec![Color::Blue, Color::Green],
                distractors: 2
            }
        );
        assert_eq!(
            parse(&["--one-door", "red"]).buttons().unwrap(),
            robot::TaskSpec::press_one(Color::Red)
        );
        assert_eq!(
            parse(&["--one", "grey", "--size", "7"])
                .grid()
                .unwrap()
                .size,
            7
        );
        let err = parse(&["--size", "7"]).buttons().unwrap_err().to_string();
        assert!(err.starts_with("--size"), "{err}");
        let err = parse(&["--max-walls", "1"]).grid().unwrap_err().to_string();
        assert!(err.starts_with("--min-walls"), "{err}");
        let err = parse(&["--one-door", "red", "--distractors", "1"])
            .grid()
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("--distractors"), "{err}");
    }
}

/// Which world a command works in: the grid world's door tasks or the buttons world's.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum World {
    Opendoors,
    Buttons,
}

impl World {
    /// The built-in world a package's skill acts in, told from what it reads and does: the
    /// grid world's image (with or without memory) and one of its actions, or the buttons
    /// world's observation vector and continuous action. `None`: a skill of neither (an
    /// environment firl does not simulate).
    pub fn of_package(package: &crate::policy::SkillPackage) -> Option<World> {
        use crate::learn::buttons::skills as buttons;
        let meta = &package.meta;
        if meta.observation == buttons::observation_spec() && meta.action == buttons::action_spec()
        {
            Some(World::Buttons)
        } else if package.acts_in_grid_world() {
            Some(World::Opendoors)
        } else {
            None
        }
    }

    /// The world as its `--world` value spells it.
    pub fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .expect("every world is a --world value")
            .get_name()
            .to_string()
    }

    /// Refuses `package` (given by `flag`) unless it plays this world.
    pub fn require(self, package: &crate::policy::SkillPackage, flag: &str) -> Result<()> {
        let meta = &package.meta;
        match World::of_package(package) {
            Some(own) if own == self => Ok(()),
            own => bail!(
                "{flag}: {} is not a skill of the {} world (it reads {:?} observations and acts {:?}{})",
                meta.name,
                self.name(),
                meta.observation.kind,
                meta.action,
                own.map_or(String::new(), |w| format!(
                    "; it plays the {} world",
                    w.name()
                ))
            ),
        }
    }
}
