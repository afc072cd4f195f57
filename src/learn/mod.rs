//! Learning: PPO for skills, evaluation, initialisation and gradient utilities.

pub mod eval;
pub mod grad;
pub mod init;
pub mod ppo;
pub mod skills;
