//! Episode outcomes as the library keeps them: one client report, and a controller
//! version's counts (what they mean and how they are checked and counted:
//! `crate::service::outcomes`).

/// How many of a controller version's latest episode ids the server remembers, so that a
/// retried report is recognised and not counted again (older ids are forgotten).
pub const REMEMBERED_EPISODES: u64 = 65_536;
/// How one episode ended, as its client reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeReport {
    /// The client's id for the episode (the name rule); a retry sends the same one.
    pub episode_id: String,
    pub success: bool,
    pub total_return: f64,
    pub steps: u32,
}

/// A controller version's outcome counts, and how often a shadow candidate agreed with it
/// on live steps (counted on the candidate).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OutcomeCounts {
    pub episodes: u64,
    pub successes: u64,
    pub return_sum: f64,
    pub steps_sum: u64,
    /// Live steps this version computed beside the live one as a shadow candidate.
    pub shadow_steps: u64,
    /// Of those, steps where it chose the same action.
    pub shadow_agreed: u64,
}
