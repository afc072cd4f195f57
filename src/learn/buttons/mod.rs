//! The buttons world's skills (Gaussian PPO with training-only shaping), its FIRL runs and
//! its baselines (flat PPO, behaviour cloning).

pub mod firl;
pub mod skills;
pub mod vec_env;
