//! Conversions between `firl.v1` messages and the domain records, with input validation that
//! names the offending field. One file per concept: skills, tasks, fits (demonstrations, jobs, reports, controllers),
//! rollout (outcomes and rollout).

mod fits;
mod rollout;
mod skills;
mod tasks;
pub use fits::*;
pub use rollout::{episode_report, episode_stats, pb_rollout_policy, rollout_policy};
pub use skills::*;
pub use tasks::*;

pub fn timestamp(ms: u64) -> Option<prost_types::Timestamp> {
    (ms > 0).then(|| prost_types::Timestamp {
        seconds: (ms / 1000) as i64,
        nanos: ((ms % 1000) * 1_000_000) as i32,
    })
}
