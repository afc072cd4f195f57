//! Policy networks: the MLP module, skill packages (weights + config + metadata), what skills
//! read (observation specs) and output (action specs), and inference.

pub mod action;
pub mod cell_mlp;
pub mod frozen;
pub mod mlp;
pub mod observation;
pub mod sb3;
pub mod skill;
pub mod tanh;

pub use action::{ActionSpec, SkillAction};
pub use cell_mlp::{CellMlp, CellMlpConfig, CellMlpWeights};
pub use frozen::FrozenMlp;
pub use mlp::{Activation, LayerWeights, Mlp, MlpConfig, argmax};
pub use observation::{InputLayout, Observation, ObservationKind, ObservationSpec};
pub use skill::{Skill, SkillMeta, SkillPackage};
