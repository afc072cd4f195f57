//! Conversions for outcomes and rollout: episode reports, their counts and the rollout
//! policy and decisions, with input validation that names the offending field.

use super::timestamp;
use crate::api::v1 as pb;
use crate::service::error::{ServiceResult, invalid};
use crate::service::outcomes::{EpisodeReport, OutcomeCounts, Z95};
use crate::service::rollout::{RolloutDecision, RolloutMode, RolloutPolicy, RolloutState};

/// A rollout policy from the wire: unset fields take the defaults (the library checks the
/// values: `create_task`, `set_rollout`).
pub fn rollout_policy(p: Option<&pb::RolloutPolicy>, prefix: &str) -> ServiceResult<RolloutPolicy> {
    let mut policy = RolloutPolicy::default();
    let Some(p) = p else {
        return Ok(policy);
    };
    policy.mode = match pb::RolloutMode::try_from(p.mode) {
        Ok(pb::RolloutMode::Immediate) => RolloutMode::Immediate,
        Ok(pb::RolloutMode::Canary) => RolloutMode::Canary,
        Ok(pb::RolloutMode::Shadow) => RolloutMode::Shadow,
        Err(_) => return Err(invalid(format!("{prefix}mode: unknown value {}", p.mode))),
    };
    if let Some(v) = p.canary_share {
        policy.canary_share = v;
    }
    if let Some(v) = p.min_episodes {
        policy.min_episodes = v;
    }
    if let Some(v) = p.max_episodes {
        policy.max_episodes = v;
    }
    if let Some(v) = p.margin {
        policy.margin = v;
    }
    Ok(policy)
}

pub fn pb_rollout_policy(p: &RolloutPolicy) -> pb::RolloutPolicy {
    pb::RolloutPolicy {
        mode: match p.mode {
            RolloutMode::Immediate => pb::RolloutMode::Immediate,
            RolloutMode::Canary => pb::RolloutMode::Canary,
            RolloutMode::Shadow => pb::RolloutMode::Shadow,
        } as i32,
        canary_share: Some(p.canary_share),
        min_episodes: Some(p.min_episodes),
        max_episodes: Some(p.max_episodes),
        margin: Some(p.margin),
    }
}

pub fn decision(d: &RolloutDecision) -> pb::RolloutDecision {
    pb::RolloutDecision {
        at: timestamp(d.at_ms),
        kind: d.kind.name().into(),
        version: d.version,
        by: d.by.clone(),
        reason: d.reason.clone(),
    }
}

/// The rollout fields of a `Task` reply: (candidate, rejected, decisions).
pub fn rollout_state(s: &RolloutState) -> (u32, Vec<u32>, Vec<pb::RolloutDecision>) {
    (
        s.candidate,
        s.rejected.clone(),
        s.decisions.iter().map(decision).collect(),
    )
}

pub fn episode_stats(c: &OutcomeCounts) -> pb::EpisodeStats {
    let (success_low, success_high) = c.success_interval(Z95);
    pb::EpisodeStats {
        episodes: c.episodes,
        successes: c.successes,
        success_rate: c.success_rate().unwrap_or(0.0),
        success_low,
        success_high,
        mean_return: c.mean_return().unwrap_or(0.0),
        mean_steps: c.mean_steps().unwrap_or(0.0),
        shadow_steps: c.shadow_steps,
        shadow_agreed: c.shadow_agreed,
    }
}

/// An episode's end from the wire (`episode_id` as given; the caller fills an empty one in
/// ActStream). The fields are checked by [`EpisodeReport::check`].
pub fn episode_report(e: &pb::EpisodeEnd) -> EpisodeReport {
    EpisodeReport {
        episode_id: e.episode_id.clone(),
        success: e.success,
        total_return: e.total_return,
        steps: e.steps,
    }
}
