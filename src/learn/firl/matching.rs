//! The match indicator `I(a_{t,i}, a^d_t)`: 1 when skill `i`, queried on demonstration step
//! `t`'s observation, takes the demonstrated action. Skills are frozen, so the table is
//! computed once per demonstration and reused for every epoch (and every refit that keeps
//! the skill).

use serde::{Deserialize, Serialize};

/// One action, as a skill outputs it or a demonstration records it.
#[derive(Clone, Debug, PartialEq)]
pub enum SkillAction {
    Discrete(usize),
    Continuous(Vec<f32>),
}

/// How actions are compared.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ActionMatch {
    /// Equal indices (greedy skill action vs demonstrated action).
    #[default]
    Discrete,
    /// Euclidean distance at most `epsilon`.
    Continuous { epsilon: f32 },
}

impl ActionMatch {
    /// The indicator for one pair; actions of different kinds or lengths never match.
    pub fn matches(&self, skill: &SkillAction, demo: &SkillAction) -> bool {
        match (self, skill, demo) {
            (ActionMatch::Discrete, SkillAction::Discrete(a), SkillAction::Discrete(b)) => a == b,
            (
                ActionMatch::Continuous { epsilon },
                SkillAction::Continuous(a),
                SkillAction::Continuous(b),
            ) if a.len() == b.len() => {
                let dist = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>();
                dist.sqrt() <= *epsilon
            }
            _ => false,
        }
    }
}

/// `I` for every demonstration step (rows) and skill (columns), row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct MatchTable {
    pub steps: usize,
    pub skills: usize,
    pub matched: Vec<f32>,
}

impl MatchTable {
    /// `skill_actions[i][t]` is skill `i`'s action on step `t`.
    pub fn build(
        rule: ActionMatch,
        skill_actions: &[Vec<SkillAction>],
        demo_actions: &[SkillAction],
    ) -> MatchTable {
        let steps = demo_actions.len();
        let mut table = MatchTable {
            steps,
            skills: 0,
            matched: vec![0.0; 0],
        };
        for column in skill_actions {
            table.push_skill(rule, column, demo_actions);
        }
        table
    }

    /// Adds one skill's column (lifelong learning: the other columns are kept as they are).
    pub fn push_skill(
        &mut self,
        rule: ActionMatch,
        actions: &[SkillAction],
        demo_actions: &[SkillAction],
    ) {
        assert_eq!(actions.len(), self.steps, "one skill action per demo step");
        let k = self.skills;
        let mut matched = vec![0.0; self.steps * (k + 1)];
        for t in 0..self.steps {
            matched[t * (k + 1)..t * (k + 1) + k].copy_from_slice(self.row(t));
            matched[t * (k + 1) + k] = rule.matches(&actions[t], &demo_actions[t]) as u8 as f32;
        }
        self.matched = matched;
        self.skills = k + 1;
    }

    /// Keeps the listed skill columns, in the given order (pool edits).
    pub fn select_skills(&self, columns: &[usize]) -> MatchTable {
        let mut matched = Vec::with_capacity(self.steps * columns.len());
        for t in 0..self.steps {
            matched.extend(columns.iter().map(|&c| self.row(t)[c]));
        }
        MatchTable {
            steps: self.steps,
            skills: columns.len(),
            matched,
        }
    }

    pub fn row(&self, step: usize) -> &[f32] {
        &self.matched[step * self.skills..(step + 1) * self.skills]
    }

    pub fn is_match(&self, step: usize, skill: usize) -> bool {
        self.row(step)[skill] > 0.5
    }

    /// Appends another demonstration's rows (same skills).
    pub fn append(&mut self, other: &MatchTable) {
        assert_eq!(self.skills, other.skills, "same pool");
        self.matched.extend_from_slice(&other.matched);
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
        let table = MatchTable::build(ActionMatch::Discrete, &skills, &demo);
        assert_eq!(table.matched, vec![1.0, 0.0, 1.0, 1.0, 0.0, 1.0]);
        assert_eq!(table.coverage(), 1.0);
    }

    #[test]
    fn continuous_indicator_uses_the_threshold() {
        let rule = ActionMatch::Continuous { epsilon: 0.5 };
        let demo = Continuous(vec![0.0, 0.0]);
        assert!(rule.matches(&Continuous(vec![0.3, 0.4]), &demo)); // distance exactly 0.5
        assert!(!rule.matches(&Continuous(vec![0.3, 0.41]), &demo));
        assert!(!rule.matches(&Continuous(vec![0.0]), &demo));
        assert!(!rule.matches(&Discrete(0), &demo));
    }

    #[test]
    fn adding_a_skill_keeps_existing_columns() {
        let demo = vec![Discrete(1), Discrete(2)];
        let mut table = MatchTable::build(
            ActionMatch::Discrete,
            &[vec![Discrete(1), Discrete(0)]],
            &demo,
        );
        table.push_skill(ActionMatch::Discrete, &[Discrete(0), Discrete(2)], &demo);
        assert_eq!(table.matched, vec![1.0, 0.0, 0.0, 1.0]);
        assert_eq!(table.select_skills(&[1]).matched, vec![0.0, 1.0]);
    }
}
