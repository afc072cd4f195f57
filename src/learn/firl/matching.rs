//! The match indicator `I(a_{t,i}, a^d_t)`: 1 when skill `i`, queried on demonstration step
//! `t`'s observation, takes the demonstrated action. Skills are frozen, so the table is
//! computed once per demonstration and reused for every epoch (and every refit that keeps
//! the skill).

pub use crate::policy::SkillAction;
use crate::policy::action::ActionSpec;
use serde::{Deserialize, Serialize};

/// The value of the indicator for a continuous action at distance `d` from the
/// demonstrated one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchKernel {
    /// The paper's indicator: 1 when `d ≤ ε`, else 0.
    #[default]
    Threshold,
    /// `max(0, 1 − d/ε)`: 1 for the demonstrated action itself, falling to 0 at ε, so among
    /// skills that all come within ε the closer one earns more. Where a demonstrator's own
    /// noise and gain leave several skills within ε for a whole stage, the threshold
    /// scores them equally and the controller cannot tell them apart.
    Graded,
}

impl MatchKernel {
    pub fn value(self, distance: f32, epsilon: f32) -> f32 {
        match self {
            MatchKernel::Threshold => (distance <= epsilon) as u8 as f32,
            MatchKernel::Graded => (1.0 - distance / epsilon).max(0.0),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            MatchKernel::Threshold => "threshold",
            MatchKernel::Graded => "graded",
        }
    }
}

impl std::str::FromStr for MatchKernel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "threshold" => Ok(MatchKernel::Threshold),
            "graded" => Ok(MatchKernel::Graded),
            other => Err(format!("{other:?} is not threshold or graded")),
        }
    }
}

/// How actions are compared.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum ActionMatch {
    /// Equal indices (greedy skill action vs demonstrated action).
    #[default]
    Discrete,
    /// By the distance `‖a_i − a^d‖` in units of each dimension's range of `spec`
    /// ([`ActionSpec::distance`]), through `kernel` with radius `epsilon`.
    Continuous {
        epsilon: f32,
        kernel: MatchKernel,
        spec: ActionSpec,
    },
}

impl ActionMatch {
    /// The rule for a pool of skills acting with `spec`.
    pub fn for_actions(spec: &ActionSpec, epsilon: f32, kernel: MatchKernel) -> ActionMatch {
        match spec {
            ActionSpec::Discrete { .. } => ActionMatch::Discrete,
            ActionSpec::Continuous { .. } => ActionMatch::Continuous {
                epsilon,
                kernel,
                spec: spec.clone(),
            },
        }
    }

    /// The distance behind the indicator (continuous rules; `None` for discrete ones or
    /// actions of another kind or size).
    pub fn distance(&self, skill: &SkillAction, demo: &SkillAction) -> Option<f32> {
        match self {
            ActionMatch::Discrete => None,
            ActionMatch::Continuous { spec, .. } => spec.distance(skill, demo),
        }
    }

    /// The indicator for one pair, in [0, 1]; actions of different kinds or lengths never
    /// match.
    pub fn indicator(&self, skill: &SkillAction, demo: &SkillAction) -> f32 {
        match (self, skill, demo) {
            (ActionMatch::Discrete, SkillAction::Discrete(a), SkillAction::Discrete(b)) => {
                (a == b) as u8 as f32
            }
            (
                ActionMatch::Continuous {
                    epsilon, kernel, ..
                },
                _,
                _,
            ) => self
                .distance(skill, demo)
                .map_or(0.0, |d| kernel.value(d, *epsilon)),
            _ => 0.0,
        }
    }

    /// Whether the pair matches at all (a positive indicator).
    pub fn matches(&self, skill: &SkillAction, demo: &SkillAction) -> bool {
        self.indicator(skill, demo) > 0.0
    }
}

/// `I` for every demonstration step (rows) and skill (columns), row-major: 0 or 1, or in
/// between for [`MatchKernel::Graded`].
#[derive(Clone, Debug, PartialEq)]
pub struct MatchTable {
    pub steps: usize,
    pub skills: usize,
    pub matched: Vec<f32>,
    /// For continuous actions, the distance behind each entry (same layout; `NaN` where the
    /// actions could not be compared); empty for discrete ones.
    pub distances: Vec<f32>,
}

impl MatchTable {
    /// `skill_actions[i][t]` is skill `i`'s action on step `t`.
    pub fn build(
        rule: &ActionMatch,
        skill_actions: &[Vec<SkillAction>],
        demo_actions: &[SkillAction],
    ) -> MatchTable {
        let steps = demo_actions.len();
        let mut table = MatchTable {
            steps,
            skills: 0,
            matched: vec![0.0; 0],
            distances: Vec::new(),
        };
        for column in skill_actions {
            table.push_skill(rule, column, demo_actions);
        }
        table
    }

    /// Adds one skill's column (lifelong learning: the other columns are kept as they are).
    pub fn push_skill(
        &mut self,
        rule: &ActionMatch,
        actions: &[SkillAction],
        demo_actions: &[SkillAction],
    ) {
        assert_eq!(actions.len(), self.steps, "one skill action per demo step");
        let k = self.skills;
        let continuous = matches!(rule, ActionMatch::Continuous { .. });
        let mut matched = vec![0.0; self.steps * (k + 1)];
        let mut distances = vec![0.0; if continuous { self.steps * (k + 1) } else { 0 }];
        for t in 0..self.steps {
            let row = t * (k + 1);
            matched[row..row + k].copy_from_slice(self.row(t));
            matched[row + k] = rule.indicator(&actions[t], &demo_actions[t]);
            if continuous {
                distances[row..row + k].copy_from_slice(self.distance_row(t));
                distances[row + k] = rule
                    .distance(&actions[t], &demo_actions[t])
                    .unwrap_or(f32::NAN);
            }
        }
        self.matched = matched;
        self.distances = distances;
        self.skills = k + 1;
    }

    /// The distances of step `t` to each skill's action (empty for discrete actions).
    pub fn distance_row(&self, step: usize) -> &[f32] {
        if self.distances.is_empty() {
            return &[];
        }
        &self.distances[step * self.skills..(step + 1) * self.skills]
    }

    /// Keeps the listed skill columns, in the given order (pool edits).
    pub fn select_skills(&self, columns: &[usize]) -> MatchTable {
        let mut matched = Vec::with_capacity(self.steps * columns.len());
        let mut distances = Vec::new();
        for t in 0..self.steps {
            matched.extend(columns.iter().map(|&c| self.row(t)[c]));
            if !self.distances.is_empty() {
                distances.extend(columns.iter().map(|&c| self.distance_row(t)[c]));
            }
        }
        MatchTable {
            steps: self.steps,
            skills: columns.len(),
            matched,
            distances,
        }
    }

    pub fn row(&self, step: usize) -> &[f32] {
        &self.matched[step * self.skills..(step + 1) * self.skills]
    }

    /// Whether skill `skill` matches step `step` at all (a positive indicator).
    pub fn is_match(&self, step: usize, skill: usize) -> bool {
        self.row(step)[skill] > 0.0
    }

    /// Keeps the listed steps (rows), in the given order (leave-one-demonstration-out fits).
    pub fn select_steps(&self, rows: &[usize]) -> MatchTable {
        let mut matched = Vec::with_capacity(rows.len() * self.skills);
        let mut distances = Vec::new();
        for &t in rows {
            matched.extend_from_slice(self.row(t));
            distances.extend_from_slice(self.distance_row(t));
        }
        MatchTable {
            steps: rows.len(),
            skills: self.skills,
            matched,
            distances,
        }
    }

    /// Appends another demonstration's rows (same skills).
    pub fn append(&mut self, other: &MatchTable) {
        assert_eq!(self.skills, other.skills, "same pool");
        self.matched.extend_from_slice(&other.matched);
        self.distances.extend_from_slice(&other.distances);
        self.steps += other.steps;
    }

    /// Fraction of steps on which at least one skill matches the demonstrator.
    pub fn coverage(&self) -> f64 {
        let covered = (0..self.steps)
            .filter(|&t| (0..self.skills).any(|i| self.is_match(t, i)))
            .count();
        covered as f64 / self.steps.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use SkillAction::{Continuous, Discrete};

    #[test]
    fn discrete_indicator_is_equality() {
        let demo = vec![Discrete(2), Discrete(5), Discrete(0)];
        let skills = vec![
            vec![Discrete(2), Discrete(5), Discrete(1)],
            vec![Discrete(1), Discrete(5), Discrete(0)],
        ];
        let table = MatchTable::build(&ActionMatch::Discrete, &skills, &demo);
        assert_eq!(table.matched, vec![1.0, 0.0, 1.0, 1.0, 0.0, 1.0]);
        assert_eq!(table.coverage(), 1.0);
    }

    #[test]
    fn continuous_indicator_uses_the_threshold_in_range_units() {
        let spec = ActionSpec::continuous(vec![-1.0, 0.0], vec![1.0, 1.0]);
        let rule = ActionMatch::for_actions(&spec, 0.5, MatchKernel::Threshold);
        let demo = Continuous(vec![0.0, 0.0]);
        // (0.6 / 2)² + 0.4² = 0.25: distance exactly 0.5 matches.
        assert!(rule.matches(&Continuous(vec![0.6, 0.4]), &demo));
        assert!(!rule.matches(&Continuous(vec![0.6, 0.41]), &demo));
        assert!(!rule.matches(&Continuous(vec![0.0]), &demo));
        assert!(!rule.matches(&Discrete(0), &demo));
        let skills = vec![
            vec![Continuous(vec![0.6, 0.4]), Continuous(vec![1.0, 1.0])],
            vec![Continuous(vec![-1.0, 0.0]), Continuous(vec![0.8, 0.9])],
        ];
        let demos = vec![demo, Continuous(vec![1.0, 1.0])];
        let table = MatchTable::build(&rule, &skills, &demos);
        // Step 0: skill 0 at 0.5, skill 1 at 0.5 (1/2 in the first dimension's units).
        // Step 1: skill 0 matches exactly, skill 1 at sqrt(0.1² + 0.1²).
        assert_eq!(table.matched, vec![1.0, 1.0, 1.0, 1.0]);
        let want = [0.5, 0.5, 0.0, 0.02f32.sqrt()];
        assert!(
            table
                .distances
                .iter()
                .zip(want)
                .all(|(d, w)| (d - w).abs() < 1e-6),
            "{:?}",
            table.distances
        );
        let tight = MatchTable::build(
            &ActionMatch::for_actions(&spec, 0.2, MatchKernel::Threshold),
            &skills,
            &demos,
        );
        assert_eq!(tight.matched, vec![0.0, 0.0, 1.0, 1.0]);
        let kept = tight.select_skills(&[1]);
        assert_eq!(kept.matched, vec![0.0, 1.0]);
        assert!((kept.distance_row(1)[0] - 0.02f32.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn graded_indicator_falls_linearly_to_zero_at_epsilon() {
        let spec = ActionSpec::continuous(vec![-1.0, 0.0], vec![1.0, 1.0]);
        let rule = ActionMatch::for_actions(&spec, 0.5, MatchKernel::Graded);
        let demo = Continuous(vec![0.0, 0.0]);
        // Distances by hand, in range units: 0, 0.25 (0.5 of a width-2 range), 0.4, 0.5, 0.6.
        let skills = [
            vec![0.0, 0.0],
            vec![0.5, 0.0],
            vec![0.0, 0.4],
            vec![0.6, 0.4],
            vec![0.0, 0.6],
        ];
        let values: Vec<f32> = skills
            .iter()
            .map(|a| rule.indicator(&Continuous(a.clone()), &demo))
            .collect();
        let want = [1.0, 0.5, 0.2, 0.0, 0.0];
        assert!(
            values.iter().zip(want).all(|(v, w)| (v - w).abs() < 1e-6),
            "{values:?}"
        );
        assert!(rule.matches(&Continuous(vec![0.0, 0.4]), &demo));
        assert!(!rule.matches(&Continuous(vec![0.6, 0.4]), &demo));
        // The threshold scores the first four alike; discrete actions ignore the kernel.
        let step = ActionMatch::for_actions(&spec, 0.5, MatchKernel::Threshold);
        assert_eq!(step.indicator(&Continuous(vec![0.0, 0.4]), &demo), 1.0);
        let discrete = ActionSpec::Discrete { n: 3 };
        let rule = ActionMatch::for_actions(&discrete, 0.5, MatchKernel::Graded);
        assert_eq!(rule.indicator(&Discrete(2), &Discrete(2)), 1.0);
        assert_eq!(rule.indicator(&Discrete(1), &Discrete(2)), 0.0);
    }

    #[test]
    fn adding_a_skill_keeps_existing_columns() {
        let demo = vec![Discrete(1), Discrete(2)];
        let mut table = MatchTable::build(
            &ActionMatch::Discrete,
            &[vec![Discrete(1), Discrete(0)]],
            &demo,
        );
        table.push_skill(&ActionMatch::Discrete, &[Discrete(0), Discrete(2)], &demo);
        assert_eq!(table.matched, vec![1.0, 0.0, 0.0, 1.0]);
        assert_eq!(table.select_skills(&[1]).matched, vec![0.0, 1.0]);
    }
}
