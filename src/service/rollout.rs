//! Safe promotion: how a task's new controller versions go live. `immediate` makes every
//! fitted version live at once; `canary` gives a share of new episodes to the candidate and
//! promotes or rolls it back by a sequential rule on the outcomes clients report; `shadow`
//! lets the candidate choose beside the live version on live steps (its agreement recorded)
//! until an operator promotes it. An episode never changes version midway: the version is
//! chosen once, at its start.

use super::error::{ServiceResult, invalid, not_found, precondition, shown};
use super::library::Library;
use super::outcomes::{OutcomeCounts, difference_interval};
use crate::learn::firl::evidence::standard_normal_quantile;
pub use crate::records::rollout::{
    DecisionKind, RolloutDecision, RolloutMode, RolloutPolicy, RolloutState,
};
use crate::records::{TaskRecord, now_ms};
use sha2::{Digest, Sha256};

/// The rule's overall chance of a wrong decision, spent over its looks.
pub const ALPHA: f64 = 0.05;
/// Decisions kept in a task's record (the oldest are dropped).
pub const MAX_DECISIONS: usize = 32;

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

/// Whose episode a report counted, for [`canary_verdict`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reported {
    Candidate,
    Live,
}

/// The canary rule, judged after each report. Counts are since the candidate arrived; the
/// rule waits until the candidate and the live version each have `min_episodes` (n₀). Two
/// checks, each with its own chance of error spent over its looks, on Newcombe's interval
/// `[L, U]` (method 10) on candidate − live success rate at z = Φ⁻¹(1 − α_k/2):
///
/// - **rollback**, after every candidate episode: look k = n − n₀ + 1 for a candidate with
///   n episodes, α_k = 0.05 / (k (k + 1)); `U < 0`, clearly worse: rolled back at once.
/// - **promotion**, at the candidate's episode counts n₀, 2n₀, 4n₀, … below `max_episodes`
///   and at `max_episodes` itself: look j = 0, 1, 2, …, α_j = 0.05 / ((j + 1)(j + 2));
///   `L > −margin`, not worse by more than the margin: promoted.
///
/// Each α sequence sums to 0.05, so the chance that the rule ever promotes a candidate worse
/// than the margin, or ever rolls back one that is not worse, stays under 5% however long it
/// watches. Promotion looks double the sample between them, so a candidate as good as the
/// live version is promoted within its budget; rollback looks follow every episode, so a
/// clearly worse one stops as soon as the data show it. At `max_episodes` a candidate not
/// promoted is rolled back (it could not be shown not worse). A look that falls while the
/// live version still has fewer than n₀ episodes is made when it reaches them.
pub fn canary_verdict(
    policy: &RolloutPolicy,
    live: &OutcomeCounts,
    candidate: &OutcomeCounts,
    reported: Reported,
) -> Option<Verdict> {
    let min = u64::from(policy.min_episodes);
    let max = u64::from(policy.max_episodes);
    let (nc, nl) = (candidate.episodes, live.episodes);
    let (prev_c, prev_l) = match reported {
        Reported::Candidate => (nc.saturating_sub(1), nl),
        Reported::Live => (nc, nl.saturating_sub(1)),
    };
    let ready = |c: u64, l: u64| c >= min && l >= min;
    let at_budget = nc >= max;
    if !ready(nc, nl) {
        return at_budget.then(|| {
            Verdict::RollBack(format!(
                "undecided after its budget of {max} episodes: the live version has {nl} since the candidate arrived, fewer than the {min} the rule needs"
            ))
        });
    }
    let figures = |check: &str, look: u64, alpha: f64| {
        let z = standard_normal_quantile(1.0 - alpha / 2.0);
        let (lo, hi) = difference_interval(candidate, live, z);
        let text = format!(
            "candidate {}/{} successes ({:.1}%), live {}/{} ({:.1}%) since the candidate arrived; difference in [{:+.3}, {:+.3}] at {check} look {look} (z {z:.2}), margin {}",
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
        (lo, hi, text)
    };
    // The rollback check: due after a candidate episode, or when the live version has just
    // become ready.
    if reported == Reported::Candidate || !ready(prev_c, prev_l) {
        let k = nc - min + 1;
        let (_, hi, text) = figures("rollback", k, ALPHA / (k as f64 * (k as f64 + 1.0)));
        if hi < 0.0 {
            return Some(Verdict::RollBack(format!("clearly worse: {text}")));
        }
    }
    // The promotion check: due when the candidate reaches its next look, or when the live
    // version has just become ready with one pending.
    let look = promotion_look(nc, min, max);
    let due = !ready(prev_c, prev_l) || promotion_look(prev_c, min, max) != look;
    if due {
        let (lo, _, text) = figures(
            "promotion",
            look,
            ALPHA / ((look as f64 + 1.0) * (look as f64 + 2.0)),
        );
        if lo > -policy.margin {
            return Some(Verdict::Promote(format!("not worse: {text}")));
        }
        if at_budget {
            return Some(Verdict::RollBack(format!(
                "undecided after its budget of {max} episodes: {text}"
            )));
        }
    }
    None
}

/// The promotion look a candidate with `n ≥ min` episodes has reached: j for n in
/// [min·2^j, min·2^(j+1)) below `max`; at `max`, the look after the last of those.
fn promotion_look(n: u64, min: u64, max: u64) -> u64 {
    let doublings = |n: u64| (n / min.max(1)).max(1).ilog2() as u64;
    if n >= max {
        // The look index of the last doubling strictly below max, plus one.
        let last = (0..64u64)
            .take_while(|&j| min.saturating_mul(1 << j) < max)
            .last();
        return last.map_or(0, |j| j + 1);
    }
    doublings(n)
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
            if !lib.store.has_controller(task, version)? {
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
            if !lib.store.has_controller(task, to_version)? {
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

    /// Another replica counted an episode of `version` (its outcome record changed in the
    /// shared library): the leader judges it as if reported here.
    pub async fn outcome_counted(&self, task: &str, version: u32) -> ServiceResult<()> {
        self.judge_rollout(task, version).await
    }

    /// Judges every canary in flight (a replica that just became the leader: reports counted
    /// while no replica led, or while the leader was cut off, are judged now).
    pub async fn judge_every_rollout(&self) -> ServiceResult<()> {
        for t in self.store.tasks()? {
            if t.rollout.mode == RolloutMode::Canary && t.rollout_state.candidate != 0 {
                self.judge_rollout(&t.name, t.rollout_state.candidate)
                    .await?;
                self.judge_rollout(&t.name, t.controller_version).await?;
            }
        }
        Ok(())
    }

    /// After an episode of `version` was counted: applies the canary rule's verdict, if it
    /// has one (see [`canary_verdict`] for when it looks). On a shared library only the
    /// elected leader decides; the others' counts reach it through its watch.
    pub(super) async fn judge_rollout(&self, task: &str, version: u32) -> ServiceResult<()> {
        if !self.store.leads_rollouts() {
            return Ok(());
        }
        let t = self.task(task)?;
        if t.rollout.mode != RolloutMode::Canary || t.rollout_state.candidate == 0 {
            return Ok(());
        }
        let candidate = t.rollout_state.candidate;
        let reported = if version == candidate {
            Reported::Candidate
        } else if version == t.controller_version {
            Reported::Live
        } else {
            return Ok(());
        };
        if self.verdict(&t, reported)?.is_none() {
            return Ok(());
        }
        self.edit_rollout(task, |t, lib| {
            // Judged again under the lock: another report may have decided meanwhile.
            if t.rollout_state.candidate != candidate {
                return Ok(());
            }
            match lib.verdict(t, reported)? {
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

    fn verdict(&self, t: &TaskRecord, reported: Reported) -> ServiceResult<Option<Verdict>> {
        let live = self
            .store
            .outcome_counts(&t.name, t.controller_version)?
            .since(&t.rollout_state.baseline);
        let candidate = self
            .store
            .outcome_counts(&t.name, t.rollout_state.candidate)?;
        Ok(canary_verdict(&t.rollout, &live, &candidate, reported))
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
            let _g = self.store.lock_tasks()?;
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

    use Reported::{Candidate, Live};

    #[test]
    fn a_clearly_worse_candidate_is_rolled_back_at_the_first_look() {
        let v = canary_verdict(&canary(), &counts(95, 100), &counts(0, 10), Candidate);
        assert!(
            matches!(v, Some(Verdict::RollBack(ref why)) if why.starts_with("clearly worse")),
            "{v:?}"
        );
    }

    #[test]
    fn a_better_candidate_is_promoted_and_nothing_is_decided_early() {
        assert_eq!(
            canary_verdict(&canary(), &counts(0, 100), &counts(9, 9), Candidate),
            None
        );
        assert_eq!(
            canary_verdict(&canary(), &counts(0, 9), &counts(10, 10), Candidate),
            None
        );
        let v = canary_verdict(&canary(), &counts(0, 20), &counts(10, 10), Candidate);
        assert!(matches!(v, Some(Verdict::Promote(_))), "{v:?}");
        // The look that fell while the live version had too few is made when it has them.
        let v = canary_verdict(&canary(), &counts(0, 10), &counts(14, 14), Live);
        assert!(
            matches!(v, Some(Verdict::Promote(ref why)) if why.contains("promotion look 0")),
            "{v:?}"
        );
    }

    #[test]
    fn promotion_looks_double_the_sample_and_the_budget_is_the_last() {
        let looks: Vec<u64> = [30, 59, 60, 119, 120, 240, 480, 959, 960, 999, 1000]
            .iter()
            .map(|&n| promotion_look(n, 30, 1000))
            .collect();
        assert_eq!(looks, [0, 0, 1, 1, 2, 3, 4, 4, 5, 5, 6]);
        assert_eq!(promotion_look(10, 10, 10), 0);
        // Between looks an equal candidate is left alone; at its budget it is rolled back.
        let p = RolloutPolicy {
            max_episodes: 100,
            ..canary()
        };
        assert_eq!(
            canary_verdict(&p, &counts(45, 90), &counts(25, 50), Candidate),
            None
        );
        let v = canary_verdict(&p, &counts(90, 180), &counts(50, 100), Candidate);
        assert!(
            matches!(v, Some(Verdict::RollBack(ref why)) if why.starts_with("undecided")),
            "{v:?}"
        );
    }

    /// Seeded canaries at the default policy (share 0.1: nine live episodes per candidate
    /// episode, every report judged): the shares of runs promoted, rolled back as clearly
    /// worse, and rolled back undecided at the budget.
    fn simulate(live_rate: f64, candidate_rate: f64, runs: usize, seed: u64) -> [f64; 3] {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let p = RolloutPolicy {
            mode: RolloutMode::Canary,
            ..RolloutPolicy::default()
        };
        let mut outcomes = [0usize; 3];
        for _ in 0..runs {
            let (mut live, mut cand) = (counts(0, 0), counts(0, 0));
            'run: loop {
                for k in 0..10 {
                    let (counts, rate, who) = if k < 9 {
                        (&mut live, live_rate, Live)
                    } else {
                        (&mut cand, candidate_rate, Candidate)
                    };
                    counts.episodes += 1;
                    counts.successes += u64::from(rng.random::<f64>() < rate);
                    match canary_verdict(&p, &live, &cand, who) {
                        Some(Verdict::Promote(_)) => {
                            outcomes[0] += 1;
                            break 'run;
                        }
                        Some(Verdict::RollBack(why)) => {
                            outcomes[if why.starts_with("clearly") { 1 } else { 2 }] += 1;
                            break 'run;
                        }
                        None => {}
                    }
                }
            }
        }
        outcomes.map(|n| n as f64 / runs as f64)
    }

    /// The two errors the α spending bounds, and the power the doubling looks buy, at the
    /// defaults: a candidate 10 points worse than a 90% live version (twice the margin) is
    /// promoted in under 5% of runs; an equal one is promoted within its budget in most runs
    /// (the rest rolled back undecided at the budget) and called clearly worse in under 5%.
    #[test]
    fn the_rule_rarely_promotes_a_worse_candidate_and_promotes_an_equal_one() {
        for (candidate, seed) in [(0.8, 7), (0.9, 8), (0.95, 9)] {
            let [promoted, worse, undecided] = simulate(0.9, candidate, 100, seed);
            println!(
                "candidate {candidate} vs live 0.9: promoted {promoted}, clearly worse {worse}, undecided at the budget {undecided}"
            );
            if candidate < 0.9 {
                assert!(promoted <= 0.05, "{promoted} of worse candidates promoted");
            } else {
                assert!(
                    promoted >= 0.85,
                    "{promoted} of candidates as good promoted"
                );
                assert!(
                    worse <= 0.05,
                    "{worse} of candidates as good called clearly worse"
                );
            }
        }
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
