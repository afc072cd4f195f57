//! The valves world's skills (cloned from a smooth teacher) and its FIRL runs with the
//! service's defaults.

pub mod firl;
pub mod skills;
