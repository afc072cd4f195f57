//! Policy networks: the MLP module, skill packages (weights + config + metadata) and inference.

pub mod cell_mlp;
pub mod mlp;
pub mod skill;

pub use cell_mlp::{CellMlp, CellMlpConfig, CellMlpWeights};
pub use mlp::{Activation, LayerWeights, Mlp, MlpConfig, argmax};
pub use skill::{Skill, SkillMeta, SkillPackage};
