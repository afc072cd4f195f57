//! Where a command reads the six colour skills (`--skills`): the pool compiled into the
//! binary, so the command works from any directory, or a folder of packages `<dir>/<colour>/`.

use crate::policy::Skill;
use anyhow::{Context, Result};
use std::path::PathBuf;

/// `--skills embedded` (the default) or `--skills DIR`.
#[derive(Clone, Debug, PartialEq)]
pub enum SkillPool {
    /// The built-in skills `firl serve` seeds (`server::builtin`).
    Embedded,
    /// A folder with one package per colour (`<dir>/red/`, …).
    Dir(PathBuf),
}

impl SkillPool {
    pub const EMBEDDED: &str = "embedded";

    /// The six skills, in the order of `Color::ALL`.
    pub fn load(&self) -> Result<Vec<Skill>> {
        match self {
            SkillPool::Embedded => crate::server::builtin::packages()
                .context("the embedded skill pool")?
                .into_iter()
                .map(Skill::new)
                .collect(),
            SkillPool::Dir(dir) => crate::learn::skills::load_color_pool(dir).with_context(|| {
                format!(
                    "--skills {} (a folder of skill packages; `--skills {}` uses the pool built into firl)",
                    dir.display(),
                    Self::EMBEDDED
                )
            }),
        }
    }
}

impl std::str::FromStr for SkillPool {
    type Err = String;

    fn from_str(s: &str) -> Result<SkillPool, String> {
        match s {
            "" => Err("--skills: empty (give `embedded` or a folder)".into()),
            Self::EMBEDDED => Ok(SkillPool::Embedded),
            dir => Ok(SkillPool::Dir(PathBuf::from(dir))),
        }
    }
}

impl From<PathBuf> for SkillPool {
    fn from(p: PathBuf) -> SkillPool {
        match p.to_str() {
            Some(SkillPool::EMBEDDED) => SkillPool::Embedded,
            _ => SkillPool::Dir(p),
        }
    }
}

/// As its flag value (`embedded` or the folder), e.g. in `firl reproduce`'s results.md.
impl serde::Serialize for SkillPool {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl std::fmt::Display for SkillPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SkillPool::Embedded => f.write_str(Self::EMBEDDED),
            SkillPool::Dir(d) => write!(f, "{}", d.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SkillPool;
    use crate::env::Color;

    #[test]
    fn the_embedded_pool_loads_from_anywhere_in_colour_order() {
        let pool = "embedded".parse::<SkillPool>().unwrap().load().unwrap();
        let names: Vec<&str> = pool.iter().map(|s| s.name()).collect();
        let expected: Vec<String> = Color::ALL
            .iter()
            .map(|&c| crate::learn::skills::skill_name(c))
            .collect();
        assert_eq!(names, expected);
    }

    #[test]
    fn a_missing_folder_says_how_to_use_the_embedded_pool() {
        let Err(err) = "no/such/skills".parse::<SkillPool>().unwrap().load() else {
            panic!("a missing folder loaded");
        };
        let text = format!("{err:#}");
        assert!(
            text.contains("--skills no/such/skills") && text.contains("`--skills embedded`"),
            "{text}"
        );
    }
}
