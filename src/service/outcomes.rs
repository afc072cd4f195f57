//! Episode outcomes: how each episode a controller version acted in ended, as clients report
//! it (ActStream's `episode_end`, `ReportEpisode`), counted per version exactly once per
//! episode id, with the intervals that `firl task stats` shows and the rollout rule reads
//! ([`super::rollout`]).

use super::error::{ServiceResult, invalid, not_found, shown};
use super::library::Library;
use super::names::check_name;
pub use crate::records::outcomes::{EpisodeReport, OutcomeCounts, REMEMBERED_EPISODES};

/// Returns beyond this magnitude are refused: every stored sum stays finite.
pub const MAX_ABS_RETURN: f64 = 1e12;
/// The longest episode a report may claim, in steps.
pub const MAX_EPISODE_STEPS: u32 = 1_000_000_000;
/// The two-sided 95% normal quantile.
pub const Z95: f64 = 1.959_963_984_540_054;

impl EpisodeReport {
    /// Checks every field; errors name `{prefix}{field}`.
    pub fn check(&self, prefix: &str) -> ServiceResult<()> {
        check_name(&format!("{prefix}episode_id"), &self.episode_id)?;
        if !self.total_return.is_finite() || self.total_return.abs() > MAX_ABS_RETURN {
            return Err(invalid(format!(
                "{prefix}total_return: {} is not a finite return within ±{MAX_ABS_RETURN:e}",
                self.total_return
            )));
        }
        if self.steps == 0 || self.steps > MAX_EPISODE_STEPS {
            return Err(invalid(format!(
                "{prefix}steps: {} is not an episode length (1..={MAX_EPISODE_STEPS})",
                self.steps
            )));
        }
        Ok(())
    }
}

impl OutcomeCounts {
    pub fn add(&mut self, r: &EpisodeReport) {
        self.episodes += 1;
        self.successes += u64::from(r.success);
        self.return_sum += r.total_return;
        self.steps_sum += u64::from(r.steps);
    }

    /// What was counted after `baseline` (a copy of these counts taken earlier).
    pub fn since(&self, baseline: &OutcomeCounts) -> OutcomeCounts {
        OutcomeCounts {
            episodes: self.episodes.saturating_sub(baseline.episodes),
            successes: self.successes.saturating_sub(baseline.successes),
            return_sum: self.return_sum - baseline.return_sum,
            steps_sum: self.steps_sum.saturating_sub(baseline.steps_sum),
            shadow_steps: self.shadow_steps.saturating_sub(baseline.shadow_steps),
            shadow_agreed: self.shadow_agreed.saturating_sub(baseline.shadow_agreed),
        }
    }

    pub fn success_rate(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.successes as f64 / self.episodes as f64)
    }

    /// The Wilson score interval on the success rate at normal quantile `z`; (0, 1) with no
    /// episodes.
    pub fn success_interval(&self, z: f64) -> (f64, f64) {
        wilson(self.successes, self.episodes, z)
    }

    pub fn mean_return(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.return_sum / self.episodes as f64)
    }

    pub fn mean_steps(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.steps_sum as f64 / self.episodes as f64)
    }

    pub fn shadow_agreement(&self) -> Option<f64> {
        (self.shadow_steps > 0).then(|| self.shadow_agreed as f64 / self.shadow_steps as f64)
    }
}

/// Wilson's score interval for `successes` of `n` at normal quantile `z` (it stays inside
/// [0, 1] and is not degenerate at 0 or n successes, unlike the normal approximation).
pub fn wilson(successes: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Newcombe's hybrid score interval (his method 10, 1998) for the difference of two success
/// rates `a − b`, from each one's Wilson interval at `z`.
pub fn difference_interval(a: &OutcomeCounts, b: &OutcomeCounts, z: f64) -> (f64, f64) {
    let pa = a.success_rate().unwrap_or(0.0);
    let pb = b.success_rate().unwrap_or(0.0);
    let (la, ua) = a.success_interval(z);
    let (lb, ub) = b.success_interval(z);
    let d = pa - pb;
    (
        d - ((pa - la).powi(2) + (ub - pb).powi(2)).sqrt(),
        d + ((ua - pa).powi(2) + (pb - lb).powi(2)).sqrt(),
    )
}

/// What a report did.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeCounted {
    /// False when this episode id was already counted (a retry): nothing changed.
    pub recorded: bool,
    /// The version's counts after the report.
    pub counts: OutcomeCounts,
}

impl Library {
    /// Counts how an episode acted in by `task`'s controller `version` ended (once per
    /// episode id), durably, then lets the task's rollout rule look at the new figures.
    pub async fn report_episode(
        &self,
        task: &str,
        version: u32,
        report: &EpisodeReport,
        prefix: &str,
    ) -> ServiceResult<EpisodeCounted> {
        report.check(prefix)?;
        self.task(task)?;
        if version == 0 {
            return Err(invalid(
                "controller_version: say which controller version acted (the controller_version of the episode's ActResponses)",
            ));
        }
        if !self.store.has_controller(task, version)? {
            return Err(not_found(format!(
                "controller_version: task {} has no controller {version}",
                shown(task)
            )));
        }
        let shadow = self.take_shadow(task, version);
        let (recorded, counts) = self
            .store
            .record_episode(task, version, report, shadow)
            .inspect_err(|_| self.return_shadow(task, version, shadow))?;
        self.store.durable().await?;
        if recorded {
            self.judge_rollout(task, version).await?;
        }
        Ok(EpisodeCounted { recorded, counts })
    }

    /// Every controller version of `task`, oldest first, with its counts (zero when nothing
    /// was reported), pending shadow agreement included.
    pub fn outcomes(&self, task: &str) -> ServiceResult<Vec<(u32, OutcomeCounts)>> {
        self.task(task)?;
        let reported: std::collections::HashMap<u32, OutcomeCounts> =
            self.store.task_outcomes(task)?.into_iter().collect();
        let latest = self.store.latest_controller_version(task)?;
        Ok((1..=latest)
            .map(|version| {
                let stored = reported.get(&version).copied().unwrap_or_default();
                (version, self.with_pending_shadow(task, version, stored))
            })
            .collect())
    }

    /// One version's counts (zero when nothing was reported), pending shadow agreement
    /// included.
    pub fn version_outcomes(&self, task: &str, version: u32) -> ServiceResult<OutcomeCounts> {
        let stored = self.store.outcome_counts(task, version)?;
        Ok(self.with_pending_shadow(task, version, stored))
    }

    /// Stored counts plus the shadow agreement counted in memory since the last store.
    fn with_pending_shadow(
        &self,
        task: &str,
        version: u32,
        mut counts: OutcomeCounts,
    ) -> OutcomeCounts {
        let (steps, agreed) = self.pending_shadow(task, version);
        counts.shadow_steps += steps;
        counts.shadow_agreed += agreed;
        counts
    }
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

    /// Wilson's interval against values computed by hand from its formula (and R's
    /// `prop.test(correct = FALSE)` for 8 of 10: 0.4902 – 0.9433).
    #[test]
    fn wilson_intervals_match_known_values() {
        let (lo, hi) = wilson(8, 10, Z95);
        assert!(
            (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 10, Z95);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.2775).abs() < 1e-4, "{hi}");
        assert_eq!(wilson(0, 0, Z95), (0.0, 1.0));
    }

    /// Newcombe's example 1 of method 10: 56/70 against 48/80, interval 0.0524 – 0.3339.
    #[test]
    fn newcombe_difference_matches_his_worked_example() {
        let (lo, hi) = difference_interval(&counts(56, 70), &counts(48, 80), Z95);
        assert!(
            (lo - 0.0524).abs() < 1e-4 && (hi - 0.3339).abs() < 1e-4,
            "{lo} {hi}"
        );
    }

    #[test]
    fn bad_reports_are_refused_naming_the_field() {
        let good = EpisodeReport {
            episode_id: "e-1".into(),
            success: true,
            total_return: 0.5,
            steps: 12,
        };
        assert!(good.check("").is_ok());
        for (bad, field) in [
            (
                EpisodeReport {
                    episode_id: String::new(),
                    ..good.clone()
                },
                "episode_end.episode_id",
            ),
            (
                EpisodeReport {
                    total_return: f64::NAN,
                    ..good.clone()
                },
                "episode_end.total_return",
            ),
            (
                EpisodeReport {
                    total_return: -3e38,
                    ..good.clone()
                },
                "episode_end.total_return",
            ),
            (
                EpisodeReport {
                    steps: 0,
                    ..good.clone()
                },
                "episode_end.steps",
            ),
        ] {
            let e = bad.check("episode_end.").unwrap_err().to_string();
            assert!(e.starts_with(field), "{e}");
        }
    }
}
