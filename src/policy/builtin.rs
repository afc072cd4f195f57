//! The skill pools compiled into the binary (checksums verified on load), so every command
//! runs from any directory: the grid world's six colour skills of `skills/` (memoryless),
//! `skills/memory/` (door memory) and `skills/unseen/` (door memory and unseen-cell counts),
//! one of which `firl serve` seeds (`server::builtin`), and the buttons world's six press
//! skills of `skills/robot/`.

use super::SkillPackage;
use serde::{Deserialize, Serialize};

macro_rules! package {
    ($dir:literal, $color:literal) => {
        (
            include_bytes!(concat!("../../", $dir, "/", $color, "/skill.json")).as_slice(),
            include_bytes!(concat!("../../", $dir, "/", $color, "/network.json")).as_slice(),
            include_bytes!(concat!("../../", $dir, "/", $color, "/weights.safetensors")).as_slice(),
        )
    };
}

macro_rules! pool {
    ($dir:literal) => {
        [
            package!($dir, "red"),
            package!($dir, "green"),
            package!($dir, "blue"),
            package!($dir, "purple"),
            package!($dir, "yellow"),
            package!($dir, "grey"),
        ]
    };
}

type Files = [(&'static [u8], &'static [u8], &'static [u8]); 6];

const MEMORYLESS: Files = pool!("skills");
const DOOR_MEMORY: Files = pool!("skills/memory");
const UNSEEN_CELLS: Files = pool!("skills/unseen");
const BUTTONS: Files = pool!("skills/robot");

/// Where the buttons world's press skills were compiled from; `firl reproduce --world
/// buttons` and `firl buttons` read this path as the embedded copy when it is not a folder.
pub const BUTTONS_DIR: &str = "skills/robot";

/// The buttons world's six press skills (red … grey), checksums verified.
pub fn buttons_packages() -> anyhow::Result<Vec<SkillPackage>> {
    BUTTONS
        .iter()
        .map(|(m, n, w)| SkillPackage::from_files(m, n, w))
        .collect()
}

/// Which committed pool (docs/skill-pools.md).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum BuiltinPool {
    /// `skills/`: the 147 image values only (the paper's setting; `firl reproduce`).
    Memoryless,
    /// `skills/memory/`: the image and the door memory.
    DoorMemory,
    /// `skills/unseen/`: the image, the door memory and the unseen-cell counts; the best on
    /// the door tasks, and what `firl serve` seeds.
    #[default]
    UnseenCells,
}

impl BuiltinPool {
    pub const ALL: [BuiltinPool; 3] = [
        BuiltinPool::Memoryless,
        BuiltinPool::DoorMemory,
        BuiltinPool::UnseenCells,
    ];

    pub fn name(self) -> &'static str {
        match self {
            BuiltinPool::Memoryless => "memoryless",
            BuiltinPool::DoorMemory => "door-memory",
            BuiltinPool::UnseenCells => "unseen-cells",
        }
    }

    /// The repository directory the pool was compiled from.
    pub fn dir(self) -> &'static str {
        match self {
            BuiltinPool::Memoryless => "skills",
            BuiltinPool::DoorMemory => "skills/memory",
            BuiltinPool::UnseenCells => "skills/unseen",
        }
    }

    fn files(self) -> &'static Files {
        match self {
            BuiltinPool::Memoryless => &MEMORYLESS,
            BuiltinPool::DoorMemory => &DOOR_MEMORY,
            BuiltinPool::UnseenCells => &UNSEEN_CELLS,
        }
    }

    /// The six packages (red, green, blue, purple, yellow, grey), checksums verified.
    pub fn packages(self) -> anyhow::Result<Vec<SkillPackage>> {
        self.files()
            .iter()
            .map(|(m, n, w)| SkillPackage::from_files(m, n, w))
            .collect()
    }
}

impl std::str::FromStr for BuiltinPool {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        BuiltinPool::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                format!("{s:?} is not a built-in pool (memoryless, door-memory, unseen-cells)")
            })
    }
}

/// The memoryless pool's packages (the paper's setting: `firl reproduce`, `eval-pool`).
pub fn packages() -> anyhow::Result<Vec<SkillPackage>> {
    BuiltinPool::Memoryless.packages()
}
