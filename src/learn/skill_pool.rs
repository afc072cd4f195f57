//! Where a command reads the six colour skills (`--skills`): one of the pools compiled into
//! the binary (`memoryless`, `door-memory`, `unseen-cells`), so the command works from any
//! directory, or a folder of packages `<dir>/<colour>/`.

use crate::policy::Skill;
use crate::policy::builtin::BuiltinPool;
use anyhow::{Context, Result};
use std::path::PathBuf;

/// `--skills memoryless|door-memory|unseen-cells` or `--skills DIR`.
#[derive(Clone, Debug, PartialEq)]
pub enum SkillPool {
    /// A pool built into firl (`policy::builtin`, compiled from the repository's folders).
    Builtin(BuiltinPool),
    /// A folder with one package per colour (`<dir>/red/`, …).
    Dir(PathBuf),
}

impl SkillPool {
    /// The default of the commands that read one pool (`fit`, `eval-pool`, `bench fit`): the
    /// memoryless skills, the paper's setting.
    pub const MEMORYLESS: &str = "memoryless";

    /// The six skills, in the order of `Color::ALL`: grid-world skills (the commands that
    /// read a pool play door episodes), anything else refused naming the skill.
    pub fn load(&self) -> Result<Vec<Skill>> {
        let skills = self.load_any()?;
        if let Some(skill) = skills.iter().find(|s| !s.package.acts_in_grid_world()) {
            let meta = &skill.package.meta;
            anyhow::bail!(
                "--skills: {} is not a grid-world skill (it reads a {:?} observation and acts \
                 {:?}); this command plays door episodes (the buttons world's commands are \
                 under `firl buttons`)",
                meta.name,
                meta.observation.kind,
                meta.action
            );
        }
        Ok(skills)
    }

    fn load_any(&self) -> Result<Vec<Skill>> {
        match self {
            SkillPool::Builtin(pool) => pool
                .packages()
                .with_context(|| format!("the built-in {} pool", pool.name()))?
                .into_iter()
                .map(Skill::new)
                .collect(),
            SkillPool::Dir(dir) => crate::learn::skills::load_color_pool(dir).with_context(|| {
                format!(
                    "--skills {} (a folder of skill packages; `--skills memoryless`, \
                     `door-memory` or `unseen-cells` uses a pool built into firl)",
                    dir.display()
                )
            }),
        }
    }
}

impl std::str::FromStr for SkillPool {
    type Err = String;

    fn from_str(s: &str) -> Result<SkillPool, String> {
        if s.is_empty() {
            return Err(
                "--skills: empty (give memoryless, door-memory, unseen-cells or a folder)".into(),
            );
        }
        Ok(s.parse::<BuiltinPool>()
            .map_or_else(|_| SkillPool::Dir(PathBuf::from(s)), SkillPool::Builtin))
    }
}

impl From<PathBuf> for SkillPool {
    fn from(p: PathBuf) -> SkillPool {
        match p.to_str().map(str::parse::<BuiltinPool>) {
            Some(Ok(pool)) => SkillPool::Builtin(pool),
            _ => SkillPool::Dir(p),
        }
    }
}

/// As its flag value (the pool's name or the folder), e.g. in `firl reproduce`'s results.md.
impl serde::Serialize for SkillPool {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl std::fmt::Display for SkillPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SkillPool::Builtin(pool) => f.write_str(pool.name()),
            SkillPool::Dir(d) => write!(f, "{}", d.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SkillPool;
    use crate::env::Color;
    use crate::policy::builtin::BuiltinPool;

    #[test]
    fn each_builtin_pool_loads_from_anywhere_as_its_folder_does() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        for pool in BuiltinPool::ALL {
            let built_in = pool.name().parse::<SkillPool>().unwrap();
            assert_eq!(built_in, SkillPool::Builtin(pool));
            let skills = built_in.load().unwrap();
            let from_disk = SkillPool::Dir(root.join(pool.dir())).load().unwrap();
            for (c, (a, b)) in Color::ALL.iter().zip(skills.iter().zip(&from_disk)) {
                assert_eq!(a.name(), crate::learn::skills::skill_name(*c));
                assert_eq!(a.package, b.package, "{} {c}", pool.name());
            }
        }
    }

    #[test]
    fn a_missing_folder_says_how_to_use_a_builtin_pool() {
        let Err(err) = "no/such/skills".parse::<SkillPool>().unwrap().load() else {
            panic!("a missing folder loaded");
        };
        let text = format!("{err:#}");
        assert!(
            text.contains("--skills no/such/skills") && text.contains("`--skills memoryless`"),
            "{text}"
        );
    }
}
