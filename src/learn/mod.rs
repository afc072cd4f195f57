//! Learning: PPO for skills, evaluation, initialisation and gradient utilities.

pub mod apex;
pub mod bc;
pub mod buttons;
pub mod eval;
pub mod firl;
pub mod gae;
pub mod grad;
pub mod pool_check;
pub mod ppo;
pub mod skill_pool;
pub mod skills;
pub mod valves;
