//! Domain values on the wire, one conversion each for the client and the server: a
//! demonstration step and an action spec as `firl.v1` messages.

use super::v1 as pb;
use crate::demo::DemoStep;
use crate::policy::ActionSpec;

/// A demonstration step as sent: the observation's values, `s^m`, features, the action
/// (discrete index or continuous values) and the reward.
pub fn demo_step(s: &DemoStep) -> pb::DemoStep {
    let (action, continuous_action) = s.action.clone().into_wire();
    pb::DemoStep {
        observation: s.observation.to_values(),
        minimal: s.minimal_obs.clone(),
        features: s.features.clone(),
        action,
        continuous_action,
        reward: s.reward,
    }
}

pub fn action_spec(a: &ActionSpec) -> pb::ActionSpec {
    use pb::action_spec::Kind;
    pb::ActionSpec {
        kind: Some(match a {
            ActionSpec::Discrete { n } => Kind::Discrete(pb::DiscreteActions { n: *n as u32 }),
            ActionSpec::Continuous {
                low,
                high,
                tanh_squash,
            } => Kind::Continuous(pb::ContinuousActions {
                low: low.clone(),
                high: high.clone(),
                tanh_squash: *tanh_squash,
            }),
        }),
    }
}
