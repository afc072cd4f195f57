//! Corrections become demonstrations: when a person takes over during an ActStream episode
//! (a step's executed action differs from the one returned) and the episode then succeeds,
//! the steps from the takeover to the end are stored as a correction demonstration of the
//! task ([`super::Library::add_correction`]). Fits use them when the task learns from
//! corrections.

use super::demos::RawStep;

/// The most steps one episode's correction keeps (a longer one is dropped: a person who
/// drove that long should record a demonstration).
pub const MAX_CORRECTION_STEPS: usize = 10_000;

/// What a session keeps of the current episode for a correction.
#[derive(Debug, Default)]
pub struct CorrectionTracker {
    /// The last step, its action the one returned until the next message says otherwise.
    previous: Option<RawStep>,
    steps: usize,
    /// The episode's index of the first step taken over.
    taken_over_at: Option<usize>,
    kept: Vec<RawStep>,
    overflow: bool,
}

impl CorrectionTracker {
    /// A step arrived: `executed` and `reward` are what the client says of the previous
    /// step (the action executed when not the returned one, the reward it earned); `step`
    /// is this one, with the action the server returned.
    pub fn step(&mut self, executed: Option<u32>, reward: Option<f32>, step: RawStep) {
        self.settle(executed, reward);
        self.previous = Some(step);
        self.steps += 1;
    }

    /// The episode ended with the last step's executed action and reward: the steps from
    /// the first takeover on, if a person took over (and the correction is not too long).
    pub fn finish(
        &mut self,
        executed: Option<u32>,
        reward: Option<f32>,
    ) -> Option<(usize, Vec<RawStep>)> {
        self.settle(executed, reward);
        let first = self.taken_over_at?;
        (!self.overflow).then(|| (first, std::mem::take(&mut self.kept)))
    }

    fn settle(&mut self, executed: Option<u32>, reward: Option<f32>) {
        let Some(mut previous) = self.previous.take() else {
            return;
        };
        previous.reward = reward.unwrap_or(0.0);
        if let Some(a) = executed
            && a != previous.action
        {
            previous.action = a;
            self.taken_over_at.get_or_insert(self.steps - 1);
        }
        if self.taken_over_at.is_some() && !self.overflow {
            if self.kept.len() < MAX_CORRECTION_STEPS {
                self.kept.push(previous);
            } else {
                self.overflow = true;
                self.kept = Vec::new();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(k: u32, returned: u32) -> RawStep {
        RawStep {
            observation: vec![k as f32],
            minimal: vec![],
            features: vec![],
            action: returned,
            continuous_action: vec![],
            reward: 0.0,
        }
    }

    #[test]
    fn keeps_the_steps_from_the_first_takeover_with_executed_actions_and_rewards() {
        let mut t = CorrectionTracker::default();
        t.step(None, None, step(0, 1));
        t.step(None, Some(0.0), step(1, 1)); // step 0 executed as returned
        t.step(Some(2), Some(0.5), step(2, 1)); // step 1 taken over: action 2
        t.step(None, Some(0.0), step(3, 1)); // step 2 as returned
        let (first, kept) = t.finish(Some(0), Some(1.0)).unwrap(); // step 3 taken over
        assert_eq!(first, 1);
        let got: Vec<(f32, u32, f32)> = kept
            .iter()
            .map(|s| (s.observation[0], s.action, s.reward))
            .collect();
        assert_eq!(got, [(1.0, 2, 0.5), (2.0, 1, 0.0), (3.0, 0, 1.0)]);
    }

    #[test]
    fn no_takeover_keeps_nothing() {
        let mut t = CorrectionTracker::default();
        t.step(None, None, step(0, 1));
        t.step(Some(1), Some(0.0), step(1, 1)); // executed = returned: not a takeover
        assert!(t.finish(None, Some(1.0)).is_none());
    }
}
