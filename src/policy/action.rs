//! What a skill outputs: its action spec, the action it takes from its network's outputs,
//! and how two actions are compared (FIRL's match indicator).

use serde::{Deserialize, Serialize};

/// What a skill outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpec {
    /// Logits over `n` actions; the greedy action is their argmax.
    Discrete { n: usize },
    /// A box. The network outputs the policy's mean `u`; the action is `u` clipped to
    /// `[low, high]`, or with `tanh_squash` `low + (tanh(u) + 1) / 2 · (high − low)` (SAC and
    /// TD3 actors).
    Continuous {
        low: Vec<f32>,
        high: Vec<f32>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        tanh_squash: bool,
    },
}

/// One action, as a skill outputs it or a demonstration records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkillAction {
    Discrete(usize),
    Continuous(Vec<f32>),
}

impl SkillAction {
    pub fn discrete(&self) -> Option<usize> {
        match self {
            SkillAction::Discrete(a) => Some(*a),
            SkillAction::Continuous(_) => None,
        }
    }

    pub fn continuous(&self) -> Option<&[f32]> {
        match self {
            SkillAction::Continuous(a) => Some(a),
            SkillAction::Discrete(_) => None,
        }
    }

    /// The action as the wire and stored records carry it, `(action, continuous_action)`: the
    /// index and no values, or 0 and the values.
    pub fn into_wire(self) -> (u32, Vec<f32>) {
        match self {
            SkillAction::Discrete(a) => (a as u32, Vec::new()),
            SkillAction::Continuous(a) => (0, a),
        }
    }
}

impl ActionSpec {
    pub fn continuous(low: Vec<f32>, high: Vec<f32>) -> ActionSpec {
        ActionSpec::Continuous {
            low,
            high,
            tanh_squash: false,
        }
    }

    pub fn output_len(&self) -> usize {
        match self {
            ActionSpec::Discrete { n } => *n,
            ActionSpec::Continuous { low, .. } => low.len(),
        }
    }

    pub fn is_discrete(&self) -> bool {
        matches!(self, ActionSpec::Discrete { .. })
    }

    pub fn validate(&self) -> Result<(), String> {
        match self {
            ActionSpec::Discrete { n } if *n == 0 => Err("discrete.n: must be at least 1".into()),
            ActionSpec::Discrete { .. } => Ok(()),
            ActionSpec::Continuous { low, high, .. } => {
                if low.is_empty() || low.len() != high.len() {
                    return Err(format!(
                        "continuous: low ({}) and high ({}) need the same non-zero length",
                        low.len(),
                        high.len()
                    ));
                }
                let within = |v: &f32| v.abs() <= super::MAX_ABS_VALUE;
                if let Some(k) = low.iter().position(|v| !within(v)) {
                    return Err(format!(
                        "continuous.low[{k}]: {} must be finite, within ±1e9",
                        low[k]
                    ));
                }
                if let Some(k) = high.iter().position(|v| !within(v)) {
                    return Err(format!(
                        "continuous.high[{k}]: {} must be finite, within ±1e9",
                        high[k]
                    ));
                }
                match low.iter().zip(high).position(|(l, h)| l > h) {
                    Some(k) => Err(format!(
                        "continuous.low[{k}]: {} is above high[{k}] {}; low <= high",
                        low[k], high[k]
                    )),
                    None => Ok(()),
                }
            }
        }
    }

    /// Whether skills with these specs can share a pool: the same kind and size of action,
    /// and for boxes the same bounds (the match distance is measured in their units).
    pub fn compatible(&self, other: &ActionSpec) -> bool {
        match (self, other) {
            (ActionSpec::Discrete { n: a }, ActionSpec::Discrete { n: b }) => a == b,
            (
                ActionSpec::Continuous { low, high, .. },
                ActionSpec::Continuous {
                    low: low2,
                    high: high2,
                    ..
                },
            ) => low == low2 && high == high2,
            _ => false,
        }
    }

    /// The action for one row of network outputs (`output_len()` values): the argmax (ties
    /// to the lowest index), or the mean clipped or squashed into the box.
    pub fn action(&self, outputs: &[f32]) -> SkillAction {
        match self {
            ActionSpec::Discrete { .. } => SkillAction::Discrete(super::argmax(outputs)),
            ActionSpec::Continuous {
                low,
                high,
                tanh_squash,
            } => SkillAction::Continuous(
                outputs
                    .iter()
                    .zip(low.iter().zip(high))
                    .map(|(&u, (&l, &h))| {
                        if *tanh_squash {
                            // The order of SB3's `unscale_action`, in f32 like its numpy.
                            l + (0.5 * (u.tanh() + 1.0)) * (h - l)
                        } else {
                            u.clamp(l, h)
                        }
                    })
                    .collect(),
            ),
        }
    }

    /// The distance between two continuous actions in units of each dimension's range
    /// (`‖(a − b) / (high − low)‖₂`; a dimension with `low == high` counts in its own units),
    /// or `None` when either is not a continuous action of this spec's size.
    pub fn distance(&self, a: &SkillAction, b: &SkillAction) -> Option<f32> {
        let ActionSpec::Continuous { low, high, .. } = self else {
            return None;
        };
        let (a, b) = (a.continuous()?, b.continuous()?);
        if a.len() != low.len() || b.len() != low.len() {
            return None;
        }
        let sum: f32 = a
            .iter()
            .zip(b)
            .zip(low.iter().zip(high))
            .map(|((x, y), (l, h))| {
                let range = if h > l { h - l } else { 1.0 };
                ((x - y) / range).powi(2)
            })
            .sum();
        Some(sum.sqrt())
    }

    /// Checks a demonstrated action against this spec; errors name `field`.
    pub fn check(&self, field: &str, action: &SkillAction) -> Result<(), String> {
        match (self, action) {
            (ActionSpec::Discrete { n }, SkillAction::Discrete(a)) if a < n => Ok(()),
            (ActionSpec::Discrete { n }, SkillAction::Discrete(a)) => {
                Err(format!("{field}.action: {a} is outside 0..{n}"))
            }
            (ActionSpec::Discrete { .. }, SkillAction::Continuous(_)) => Err(format!(
                "{field}.continuous_action: the pool's skills have discrete actions; send action"
            )),
            (ActionSpec::Continuous { low, high, .. }, SkillAction::Continuous(a)) => {
                if a.len() != low.len() {
                    return Err(format!(
                        "{field}.continuous_action: {} values, the pool's skills act with {}",
                        a.len(),
                        low.len()
                    ));
                }
                match a
                    .iter()
                    .zip(low.iter().zip(high))
                    .position(|(v, (l, h))| !(v.is_finite() && l <= v && v <= h))
                {
                    Some(k) => Err(format!(
                        "{field}.continuous_action[{k}]: {} is outside [{}, {}]",
                        a[k], low[k], high[k]
                    )),
                    None => Ok(()),
                }
            }
            (ActionSpec::Continuous { low, .. }, SkillAction::Discrete(_)) => Err(format!(
                "{field}.continuous_action: the pool's skills act with {} continuous values",
                low.len()
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed(squash: bool) -> ActionSpec {
        ActionSpec::Continuous {
            low: vec![-2.0, 0.0],
            high: vec![2.0, 1.0],
            tanh_squash: squash,
        }
    }

    #[test]
    fn actions_from_outputs() {
        assert_eq!(
            ActionSpec::Discrete { n: 3 }.action(&[0.1, 0.7, 0.7]),
            SkillAction::Discrete(1)
        );
        assert_eq!(
            boxed(false).action(&[3.5, 0.25]),
            SkillAction::Continuous(vec![2.0, 0.25])
        );
        // tanh(0) = 0 → the middle of each range; large outputs approach the bounds.
        assert_eq!(
            boxed(true).action(&[0.0, 0.0]),
            SkillAction::Continuous(vec![0.0, 0.5])
        );
        let SkillAction::Continuous(a) = boxed(true).action(&[1.0, -1.0]) else {
            panic!()
        };
        let t = 1f32.tanh();
        assert!((a[0] - 2.0 * t).abs() < 1e-6 && (a[1] - (1.0 - t) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn distance_is_in_units_of_each_range() {
        let spec = boxed(false);
        let a = SkillAction::Continuous(vec![1.0, 0.5]);
        let b = SkillAction::Continuous(vec![-1.0, 0.2]);
        // ((1 − −1)/4)² + ((0.5 − 0.2)/1)² = 0.25 + 0.09 → sqrt(0.34)
        let d = spec.distance(&a, &b).unwrap();
        assert!((d - 0.34f32.sqrt()).abs() < 1e-6, "{d}");
        assert_eq!(spec.distance(&a, &SkillAction::Discrete(1)), None);
        assert_eq!(spec.distance(&a, &SkillAction::Continuous(vec![0.0])), None);
        assert_eq!(ActionSpec::Discrete { n: 2 }.distance(&a, &b), None);
    }

    #[test]
    fn specs_and_demonstrated_actions_are_checked() {
        assert!(boxed(false).validate().is_ok());
        let bad = ActionSpec::continuous(vec![1.0], vec![0.0]);
        assert!(
            bad.validate()
                .unwrap_err()
                .starts_with("continuous.low[0]: 1 is above high[0]")
        );
        let err = boxed(false)
            .check("steps[2]", &SkillAction::Continuous(vec![0.0, 1.5]))
            .unwrap_err();
        assert!(err.starts_with("steps[2].continuous_action[1]"), "{err}");
        assert!(
            ActionSpec::Discrete { n: 7 }
                .check("steps[0]", &SkillAction::Discrete(7))
                .is_err()
        );
        assert!(!boxed(false).compatible(&ActionSpec::Discrete { n: 2 }));
        assert!(boxed(false).compatible(&boxed(true)));
    }

    #[test]
    fn stored_specs_without_the_squash_flag_still_read() {
        let old = r#"{"continuous":{"low":[-1.0],"high":[1.0]}}"#;
        let spec: ActionSpec = serde_json::from_str(old).unwrap();
        assert_eq!(spec, ActionSpec::continuous(vec![-1.0], vec![1.0]));
        assert_eq!(serde_json::to_string(&spec).unwrap(), old);
    }
}
