//! Safe promotion: how a task's new controller versions go live. `immediate` makes every
//! fitted version live at once; `canary` gives a share of new episodes to the candidate and
//! promotes or rolls it back by a sequential rule on the outcomes clients report; `shadow`
//! lets the candidate choose beside the live version on live steps (its agreement recorded)
//! until an operator promotes it. An episode never changes version midway: the version is
//! chosen once, at its start.

use super::error::{ServiceResult, invalid, not_found, precondition, shown};
use super::library::Library;
use super::outcomes::{OutcomeCounts, difference_interval};
use super::records::{TaskRecord, now_ms};
use crate::learn::firl::evidence::standard_normal_quantile;
use sha2::{Digest, Sha256};

/// The rule's overall chance of a wrong decision, spent over its looks.
pub const ALPHA: f64 = 0.05;
/// Decisions kept in a task's record (the oldest are dropped).
pub const MAX_DECISIONS: usize = 32;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RolloutMode {
    #[default]
    Immediate,
    Canary,
    Shadow,
}

impl RolloutMode {
    pub fn name(self) -> &'static str {
        match self {
            RolloutMode::Immediate => "immediate",
            RolloutMode::Canary => "canary",
            RolloutMode::Shadow => "shadow",
        }
    }
}

/// A task's rollout policy.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutPolicy {
    pub mode: RolloutMode,
    /// Canary: the share of new episodes that go to the candidate, in (0, 1].
    pub canary_share: f64,
    /// Canary: episodes the candidate and the live version each need before the rule looks.
    pub min_episodes: u32,
    /// Canary: the candidate's episode budget; still undecided there, it is rolled back.
    pub max_episodes: u32,
    /// Canary: how much lower the candidate's success rate may be and still count as not
    /// worse (a non-inferiority margin, in success-rate points: 0.05 is 5 points).
    pub margin: f64,
}

impl Default for RolloutPolicy {
    fn default() -> Self {
        RolloutPolicy {
            mode: RolloutMode::Immediate,
            canary_share: 0.1,
            min_episodes: 30,
            max_episodes: 1000,
            margin: 0.05,
        }
    }
}

impl RolloutPolicy {
    /// Checks every field; errors name `{prefix}{field}`.
    pub fn check(&self, prefix: &str) -> ServiceResult<()> {
        if !(self.canary_share > 0.0 && self.canary_share <= 1.0) {
            return Err(invalid(format!(
                "{prefix}canary_share: {} is not in (0, 1]",
                self.canary_share
            )));
        }
        if !(1..=1_000_000).contains(&self.min_episodes) {
            return Err(invalid(format!(
                "{prefix}min_episodes: {} is not in 1..=1000000",
                self.min_episodes
            )));
        }
        if self.max_episodes < self.min_episodes || self.max_episodes > 1_000_000 {
            return Err(invalid(format!(
                "{prefix}max_episodes: {} is not in min_episodes ({})..=1000000",
                self.max_episodes, self.min_episodes
            )));
        }
        if !(0.0..=0.5).contains(&self.margin) {
            return Err(invalid(format!(
                "{prefix}margin: {} is not in [0, 0.5]",
                self.margin
            )));
        }
        Ok(())
    }
}

/// What a decision did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecisionKind {
    /// A fitted version became the candidate.
    Candidate,
    /// A version became live.
    Promoted,
    /// The candidate (or a live version an operator rolled back) was rejected.
    RolledBack,
    /// A candidate was replaced by a newer fit before it was decided.
    Superseded,
}

impl DecisionKind {
    pub fn name(self) -> &'static str {
        match self {
            DecisionKind::Candidate => "candidate",
            DecisionKind::Promoted => "promoted",
            DecisionKind::RolledBack => "rolled_back",
            DecisionKind::Superseded => "superseded",
        }
    }
}

/// One rollout decision, with who made it and its figures.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutDecision {
    pub at_ms: u64,
    pub kind: DecisionKind,
    pub version: u32,
    /// "rule", "operator" or "fit".
    pub by: String,
    pub reason: String,
}

/// Where a task's versions stand in its rollout.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutState {
    /// The candidate version (0: none).
    pub candidate: u32,
    pub rejected: Vec<u32>,
    /// The live version's counts when the candidate arrived: the rule compares what both
    /// got since then.
    pub baseline: OutcomeCounts,
    /// Latest last, at most [`MAX_DECISIONS`].
    pub decisions: Vec<RolloutDecision>,
}

impl RolloutState {
    fn log(&mut self, kind: DecisionKind, version: u32, by: &str, reason: String) {
        tracing::info!(decision = kind.name(), version, by, %reason, "rollout decision");
        self.decisions.push(RolloutDecision {
            at_ms: now_ms(),
            kind,
            version,
            by: by.into(),
            reason,
        });
        let excess = self.decisions.len().saturating_sub(MAX_DECISIONS);
        self.decisions.drain(..excess);
    }

    fn reject(&mut self, version: u32) {
        if !self.rejected.contains(&version) {
            self.rejected.push(version);
        }
    }
}

/// A version's role in its task.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Live,
    Candidate,
    Rejected,
    /// Neither: an earlier live version, or one never rolled out.
    Retired,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Live => "live",
            Role::Candidate => "candidate",
            Role::Rejected => "rejected",
            Role::Retired => "retired",
        }
    }
}

pub fn role(task: &TaskRecord, version: u32) -> Role {
    if version == task.controller_version {
        Role::Live
    } else if version == task.rollout_state.candidate {
        Role::Candidate
    } else if task.rollout_state.rejected.contains(&version) {
        Role::Rejected
    } else {
        Role::Retired
    }
}

/// What the sequential rule concluded.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    Promote(String),
    RollBack(String),
}

/// The canary rule. It looks after each candidate episode once the candidate and the live
/// version have each `min_episodes` since the candidate arrived; look `k` uses the normal
/// quantile of `1 − α_k/2` with `α_k = α / (k (k + 1))` (the `α_k` sum to α = 0.05 over
/// all looks, so repeated looking keeps the chance of any wrong call under 5%) and
/// Newcombe's interval `[L, U]` on (candidate − live) success rates. `U < 0`: clearly worse,
/// rolled back. `L > −margin`: not worse by more than the margin, promoted. Still open at
/// `max_episodes` candidate episodes: rolled back (it could not be shown to be not worse).
pub fn canary_verdict(
    policy: &RolloutPolicy,
    live: &OutcomeCounts,
    candidate: &OutcomeCounts,
) -> Option<Verdict> {
    let min = u64::from(policy.min_episodes);
    let (nc, nl) = (candidate.episodes, live.episodes);
    let budget = nc >= u64::from(policy.max_episodes);
    if (nc < min || nl < min) && !budget {
        return None;
    }
    let look = nc.saturating_sub(min) + 1;
    let alpha = ALPHA / (look as f64 * (look as f64 + 1.0));
    let z = standard_normal_quantile(1.0 - alpha / 2.0);
    let (lo, hi) = difference_interval(candidate, live, z);
    let figures = format!(
        "candidate {}/{} successes ({:.1}%), live {}/{} ({:.1}%) since the candidate arrived; difference in [{:+.3}, {:+.3}] at look {look} (z {z:.2}), margin {}",
        candidate.successes,
        nc,
        100.0 * candidate.success_rate().unwrap_or(0.0),
        live.successes,
        nl,
        100.0 * live.success_rate().unwrap_or(0.0),
        lo,
        hi,
        policy.margin
    );
    if nc >= min && nl >= min {
        if hi < 0.0 {
            return Some(Verdict::RollBack(format!("clearly worse: {figures}")));
        }
        if lo > -policy.margin {
            return Some(Verdict::Promote(format!("not worse: {figures}")));
        }
    }
    budget.then(|| {
        Verdict::RollBack(format!(
            "undecided after its budget of {} episodes: {figures}",
            policy.max_episodes
        ))
    })
}

/// Whether an episode keyed `key` goes to the candidate: the first 8 bytes of its SHA-256,
/// as a fraction of 2^64, below the share (the same key always gets the same answer).
pub fn routes_to_candidate(share: f64, key: &[u8]) -> bool {
    let digest = Sha256::digest(key);
    let h = u64::from_be_bytes(digest[..8].try_into().expect("8 bytes"));
    (h as f64 / 2f64.powi(64)) < share
}

impl Library {
    /// A fit stored `version`: it goes live (immediate rollout, or no live version yet) or
    /// becomes the candidate, replacing an undecided one.
    pub async fn controller_fitted(&self, task: &str, version: u32) -> ServiceResult<()> {
        self.edit_rollout(task, |t, lib| {
            if t.rollout.mode == RolloutMode::Immediate || t.controller_version == 0 {
                if version > t.controller_version {
                    t.controller_version = version;
                }
                return Ok(());
            }
            let old = t.rollout_state.candidate;
            if old != 0 {
                t.rollout_state.reject(old);
                t.rollout_state.log(
                    DecisionKind::Superseded,
                    old,
                    "fit",
                    format!("controller {version} was fitted before it was decided"),
                );
            }
            t.rollout_state.candidate = version;
            t.rollout_state.baseline = lib.store.outcome_counts(task, t.controller_version)?;
            let how = match t.rollout.mode {
                RolloutMode::Canary => format!(
                    "canary: {:.0}% of new episodes, decided by the rule after {} episodes each",
                    100.0 * t.rollout.canary_share,
                    t.rollout.min_episodes
                ),
                _ => "shadow: it chooses beside the live version; promote it by hand".into(),
            };
            t.rollout_state.log(
                DecisionKind::Candidate,
                version,
                "fit",
                format!("{how}; controller {} stays live", t.controller_version),
            );
            Ok(())
        })
        .await
        .map(drop)
    }

    /// Makes `version` (0: the candidate) live; the operator's call.
    pub async fn promote(&self, task: &str, version: u32) -> ServiceResult<TaskRecord> {
        self.edit_rollout(task, |t, lib| {
            let version = match version {
                0 if t.rollout_state.candidate == 0 => {
                    return Err(precondition(format!(
                        "version: task {} has no candidate; name the version to promote",
                        shown(task)
                    )));
                }
                0 => t.rollout_state.candidate,
                v => v,
            };
            if lib.store.controller(task, version)?.is_none() {
                return Err(not_found(format!(
                    "version: task {} has no controller {version}",
                    shown(task)
                )));
            }
            if version == t.controller_version {
                return Err(precondition(format!(
                    "version: controller {version} is already live"
                )));
            }
            let figures = lib.candidate_figures(t, version)?;
            make_live(
                t,
                version,
                "operator",
                format!("promoted by an operator; {figures}"),
            );
            Ok(())
        })
        .await
    }

    /// Rejects the candidate; with no candidate, makes `to_version` live again and rejects
    /// the live one. The operator's call.
    pub async fn rollback(&self, task: &str, to_version: u32) -> ServiceResult<TaskRecord> {
        self.edit_rollout(task, |t, lib| {
            let candidate = t.rollout_state.candidate;
            if candidate != 0 {
                if to_version != 0 {
                    return Err(precondition(format!(
                        "to_version: task {} has candidate {candidate}, which a rollback rejects; leave to_version 0",
                        shown(task)
                    )));
                }
                let figures = lib.candidate_figures(t, candidate)?;
                t.rollout_state.candidate = 0;
                t.rollout_state.reject(candidate);
                t.rollout_state.log(
                    DecisionKind::RolledBack,
                    candidate,
                    "operator",
                    format!("rolled back by an operator; {figures}"),
                );
                return Ok(());
            }
            if to_version == 0 {
                return Err(precondition(format!(
                    "to_version: task {} has no candidate; name the earlier version to make live again",
                    shown(task)
                )));
            }
            if to_version == t.controller_version {
                return Err(precondition(format!(
                    "to_version: controller {to_version} is already live"
                )));
            }
            if lib.store.controller(task, to_version)?.is_none() {
                return Err(not_found(format!(
                    "to_version: task {} has no controller {to_version}",
                    shown(task)
                )));
            }
            let old = t.controller_version;
            t.rollout_state.reject(old);
            t.rollout_state.log(
                DecisionKind::RolledBack,
                old,
                "operator",
                format!("rolled back by an operator to controller {to_version}"),
            );
            make_live(t, to_version, "operator", format!("made live again by an operator, replacing controller {old}"));
            Ok(())
        })
        .await
    }

    /// Changes a task's rollout policy. Leaving canary or shadow for immediate keeps an
    /// undecided candidate as it is until it is promoted or rolled back by hand.
    pub async fn set_rollout(
        &self,
        task: &str,
        policy: RolloutPolicy,
    ) -> ServiceResult<TaskRecord> {
        policy.check("rollout.")?;
        self.edit_rollout(task, move |t, _| {
            t.rollout = policy.clone();
            Ok(())
        })
        .await
    }

    /// After an episode of `version` was counted: applies the canary rule's verdict, if it
    /// has one. The rule looks after each candidate episode, and once when the live version
    /// reaches its minimum (so the looks are the ones its α spending counts).
    pub(super) async fn judge_rollout(&self, task: &str, version: u32) -> ServiceResult<()> {
        let t = self.task(task)?;
        if t.rollout.mode != RolloutMode::Canary || t.rollout_state.candidate == 0 {
            return Ok(());
        }
        let candidate = t.rollout_state.candidate;
        if version != candidate {
            let live = self
                .store
                .outcome_counts(task, t.controller_version)?
                .since(&t.rollout_state.baseline);
            if version != t.controller_version || live.episodes != u64::from(t.rollout.min_episodes)
            {
                return Ok(());
            }
        }
        let verdict = self.verdict(&t)?;
        if verdict.is_none() {
            return Ok(());
        }
        self.edit_rollout(task, |t, lib| {
            // Judged again under the lock: another report may have decided meanwhile.
            if t.rollout_state.candidate != candidate {
                return Ok(());
            }
            match lib.verdict(t)? {
                Some(Verdict::Promote(why)) => make_live(t, candidate, "rule", why),
                Some(Verdict::RollBack(why)) => {
                    t.rollout_state.candidate = 0;
                    t.rollout_state.reject(candidate);
                    t.rollout_state
                        .log(DecisionKind::RolledBack, candidate, "rule", why);
                }
                None => {}
            }
            Ok(())
        })
        .await
        .map(drop)
    }

    fn verdict(&self, t: &TaskRecord) -> ServiceResult<Option<Verdict>> {
        let live = self
            .store
            .outcome_counts(&t.name, t.controller_version)?
            .since(&t.rollout_state.baseline);
        let candidate = self
            .store
            .outcome_counts(&t.name, t.rollout_state.candidate)?;
        Ok(canary_verdict(&t.rollout, &live, &candidate))
    }

    fn candidate_figures(&self, t: &TaskRecord, version: u32) -> ServiceResult<String> {
        let c = self.version_outcomes(&t.name, version)?;
        let mut s = format!(
            "controller {version}: {}/{} successes",
            c.successes, c.episodes
        );
        if let Some(a) = c.shadow_agreement() {
            s += &format!(
                ", shadow agreement {:.1}% of {} steps",
                100.0 * a,
                c.shadow_steps
            );
        }
        Ok(s)
    }

    /// Read-modify-write of a task's rollout fields under the task lock, stored durably;
    /// the acting cache forgets the task's routing afterwards.
    async fn edit_rollout(
        &self,
        task: &str,
        edit: impl FnOnce(&mut TaskRecord, &Library) -> ServiceResult<()>,
    ) -> ServiceResult<TaskRecord> {
        super::names::check_name("task", task)?;
        let t = {
            let _g = self.task_lock.lock().expect("lock");
            let mut t = self.task(task)?;
            let before = t.clone();
            edit(&mut t, self)?;
            if t != before {
                t.updated_ms = now_ms();
                self.store.put_task(&t)?;
            }
            t
        };
        self.store.durable().await?;
        self.flush_shadow_of(task)?;
        self.forget_current(Some(task));
        Ok(t)
    }
}

fn make_live(t: &mut TaskRecord, version: u32, by: &str, reason: String) {
    let old = t.controller_version;
    if t.rollout_state.candidate == version {
        t.rollout_state.candidate = 0;
    }
    t.rollout_state.rejected.retain(|&v| v != version);
    t.controller_version = version;
    let fate = if t.rollout_state.rejected.contains(&old) {
        "rejected"
    } else {
        "retired"
    };
    t.rollout_state.log(
        DecisionKind::Promoted,
        version,
        by,
        format!("{reason}; controller {old} {fate}"),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(successes: u64, episodes: u64) -> OutcomeCounts {
        OutcomeCounts {
            episodes,
            successes,
            ..OutcomeCounts::default()
        }
    }

    fn canary() -> RolloutPolicy {
        RolloutPolicy {
            mode: RolloutMode::Canary,
            min_episodes: 10,
            ..RolloutPolicy::default()
        }
    }

    #[test]
    fn a_clearly_worse_candidate_is_rolled_back_at_the_first_look() {
        let v = canary_verdict(&canary(), &counts(95, 100), &counts(0, 10));
        assert!(
            matches!(v, Some(Verdict::RollBack(ref why)) if why.starts_with("clearly worse")),
            "{v:?}"
        );
    }

    #[test]
    fn a_better_candidate_is_promoted_and_nothing_is_decided_early() {
        assert_eq!(
            canary_verdict(&canary(), &counts(0, 100), &counts(9, 9)),
            None
        );
        assert_eq!(
            canary_verdict(&canary(), &counts(0, 9), &counts(10, 10)),
            None
        );
        let v = canary_verdict(&canary(), &counts(0, 20), &counts(10, 10));
        assert!(matches!(v, Some(Verdict::Promote(_))), "{v:?}");
    }

    #[test]
    fn an_equal_candidate_waits_and_an_undecided_one_is_rolled_back_at_its_budget() {
        let p = RolloutPolicy {
            max_episodes: 100,
            ..canary()
        };
        assert_eq!(canary_verdict(&p, &counts(45, 90), &counts(25, 50)), None);
        let v = canary_verdict(&p, &counts(90, 180), &counts(50, 100));
        assert!(
            matches!(v, Some(Verdict::RollBack(ref why)) if why.starts_with("undecided")),
            "{v:?}"
        );
    }

    /// The rule's α spending keeps wrong promotions rare under a look after every episode:
    /// of 200 seeded canaries of a candidate 15 points worse than a 90% live version (well
    /// beyond the 5-point margin), at most 5% are promoted.
    #[test]
    fn a_worse_candidate_is_not_promoted_under_repeated_looks() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let p = canary();
        let mut promoted = 0;
        for _ in 0..200 {
            let (mut live, mut cand) = (counts(0, 0), counts(0, 0));
            loop {
                for _ in 0..9 {
                    live.episodes += 1;
                    live.successes += u64::from(rng.random::<f64>() < 0.9);
                }
                cand.episodes += 1;
                cand.successes += u64::from(rng.random::<f64>() < 0.75);
                match canary_verdict(&p, &live, &cand) {
                    Some(Verdict::Promote(_)) => {
                        promoted += 1;
                        break;
                    }
                    Some(Verdict::RollBack(_)) => break,
                    None => {}
                }
            }
        }
        assert!(
            promoted <= 10,
            "{promoted} of 200 worse candidates promoted"
        );
    }

    #[test]
    fn routing_is_deterministic_and_follows_the_share() {
        let keys: Vec<String> = (0..4000).map(|i| format!("episode-{i}")).collect();
        let to = keys
            .iter()
            .filter(|k| routes_to_candidate(0.25, k.as_bytes()))
            .count();
        assert!((900..1100).contains(&to), "{to} of 4000");
        assert!(
            keys.iter().all(|k| routes_to_candidate(0.25, k.as_bytes())
                == routes_to_candidate(0.25, k.as_bytes()))
        );
        assert!(keys.iter().all(|k| routes_to_candidate(1.0, k.as_bytes())));
    }

    #[test]
    fn policies_out_of_range_are_refused_by_field() {
        for (p, field) in [
            (
                RolloutPolicy {
                    canary_share: 0.0,
                    ..canary()
                },
                "rollout.canary_share",
            ),
            (
                RolloutPolicy {
                    min_episodes: 0,
                    ..canary()
                },
                "rollout.min_episodes",
            ),
            (
                RolloutPolicy {
                    max_episodes: 5,
                    ..canary()
                },
                "rollout.max_episodes",
            ),
            (
                RolloutPolicy {
                    margin: f64::NAN,
                    ..canary()
                },
                "rollout.margin",
            ),
        ] {
            let e = p.check("rollout.").unwrap_err().to_string();
            assert!(e.starts_with(field), "{e}");
        }
    }
}
