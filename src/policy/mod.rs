//! Policy networks: the MLP module, skill packages (weights + config + metadata), what skills
//! read (observation specs) and output (action specs), and inference.

pub mod action;
pub mod builtin;
pub mod cell_mlp;
pub mod exact_tanh;
pub mod frozen;
pub mod init;
pub mod mlp;
pub mod observation;
pub mod sb3;
pub mod skill;
pub mod tanh;

pub use action::{ActionSpec, SkillAction};

/// The largest magnitude of a value firl stores or computes with: observation, `s^m` and
/// feature values, observation offsets, continuous action bounds and skill weights (docs/
/// operations.md "Limits and guarantees"). Far beyond any sensor's or network's range, and small enough that scaling, sums
/// over a demonstration and distances between actions stay finite in f32.
pub const MAX_ABS_VALUE: f32 = 1e9;
/// The largest magnitude of one step's reward: a demonstration's total over its at most
/// `max_demo_steps` steps stays finite (14 steps of -3e38 summed to -inf, stored as null).
pub const MAX_ABS_REWARD: f32 = 1e6;

/// Whether `v` is finite and at most `max` in magnitude.
pub fn within(v: f32, max: f32) -> bool {
    v.is_finite() && v.abs() <= max
}

/// The first index whose value is not finite or exceeds `max` in magnitude.
pub fn first_out_of_range(values: &[f32], max: f32) -> Option<usize> {
    values.iter().position(|&v| !within(v, max))
}
pub use cell_mlp::{CellMlp, CellMlpConfig, CellMlpWeights};
pub use frozen::FrozenMlp;
pub use mlp::{Activation, LayerWeights, Mlp, MlpConfig, argmax};
pub use observation::{InputLayout, Observation, ObservationKind, ObservationSpec};
pub use skill::{Skill, SkillMeta, SkillPackage};
