//! Episode records kept by the server for clients that send only MiniGrid's 147 image values
//! to pools whose skills also read the door memory or the unseen-cell counts: an ActStream
//! session holds one, unary Act carries it in `session_state`, and a demonstration's steps
//! are folded through one at upload (`env::dead_reckoning`).

use super::error::{ServiceError, ServiceResult, invalid};
use crate::demo::DemoStep;
use crate::env::OBS_LEN;
use crate::env::dead_reckoning::{DEFAULT_GRID_SIZE, DeadReckoning, ReckoningError};
use crate::policy::{Observation, SkillAction};
use serde::{Deserialize, Serialize};

/// One episode's record as the server rebuilds it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    reckoning: DeadReckoning,
    /// Steps observed so far.
    steps: u32,
    /// The discrete action returned for the last step, taken unless the client says otherwise.
    returned: Option<u32>,
    /// The step at which reckoning failed while the client sent the record itself; later
    /// steps of the episode that send only the image are refused.
    lost_at: Option<u32>,
}

fn reckoning_error(field: &str, e: ReckoningError) -> ServiceError {
    match e {
        ReckoningError::GridSize(_) => invalid(format!("grid_size: {e}")),
        ReckoningError::LeftGrid(_) => {
            invalid(format!("{field}: {e} (grid_size, executed_action)"))
        }
        ReckoningError::Image(m) => invalid(format!("{field}{m}")),
    }
}

impl EpisodeRecord {
    /// A new episode in a MiniGrid grid of side `grid_size` (0: firl's door tasks' 9).
    pub fn start(grid_size: u32) -> ServiceResult<EpisodeRecord> {
        let size = if grid_size == 0 {
            DEFAULT_GRID_SIZE
        } else {
            grid_size as usize
        };
        Ok(EpisodeRecord {
            reckoning: DeadReckoning::new(size).map_err(|e| reckoning_error("", e))?,
            steps: 0,
            returned: None,
            lost_at: None,
        })
    }

    /// Folds in the action executed since the previous step (`executed`, else the one
    /// returned then) and this step's image; returns the step's observation with the door
    /// memory and unseen-cell counts filled in. `field` names the observation in errors.
    pub fn step(
        &mut self,
        field: &str,
        executed: Option<u32>,
        image: &[u8; OBS_LEN],
    ) -> ServiceResult<Observation> {
        if let Some(step) = self.lost_at {
            return Err(invalid(format!(
                "{field}: only the image was sent, but this episode's record was lost at step {step} (the actions executed did not fit the grid while the client sent the record itself); keep sending the record, or start a new episode"
            )));
        }
        if self.steps > 0 {
            let action = executed.or(self.returned).ok_or_else(|| {
                invalid("executed_action: the previous step returned no discrete action; say which one was executed")
            })?;
            if action > 6 {
                return Err(invalid(format!(
                    "executed_action: {action} is not a MiniGrid action (0..=6)"
                )));
            }
            self.reckoning
                .act(action)
                .map_err(|e| reckoning_error(field, e))?;
        }
        self.reckoning
            .observe(image)
            .map_err(|e| reckoning_error(field, e))?;
        self.steps += 1;
        self.returned = None;
        Ok(Observation::Grid {
            image: *image,
            door_memory: Some(self.reckoning.door_memory()),
            unseen_cells: Some(self.reckoning.unseen_cells()),
        })
    }

    /// Folds in a step whose record the client sent itself: the image keeps the record
    /// current for later steps that send the image alone, but a step that cannot be reckoned
    /// (the client executed other actions and did not say so) only marks the record lost.
    pub fn follow(&mut self, field: &str, executed: Option<u32>, image: &[u8; OBS_LEN]) {
        if self.lost_at.is_none() && self.step(field, executed, image).is_err() {
            self.lost_at = Some(self.steps);
        }
        self.returned = None;
    }

    /// Remembers what the server answered for the last step.
    pub fn returned(&mut self, action: &SkillAction) {
        self.returned = match action {
            SkillAction::Discrete(a) => Some(*a as u32),
            SkillAction::Continuous(_) => None,
        };
    }

    /// Decodes and checks the record inside a sealed `session_state`
    /// ([`super::session_keys`] checked its tag first).
    pub(super) fn from_sealed(bytes: &[u8]) -> Result<EpisodeRecord, String> {
        let record: EpisodeRecord =
            postcard::from_bytes(bytes).map_err(|e| format!("not a session state ({e})"))?;
        record.reckoning.validate()?;
        if record.returned.is_some_and(|a| a > 6) {
            return Err("the returned action is not a MiniGrid action".into());
        }
        Ok(record)
    }
}

/// Fills in the door memory and unseen-cell counts of a demonstration whose grid steps carry
/// only the image, folding its steps in order (one episode from its reset; each step's action
/// is the one executed after it). Steps that already carry the record are left as sent.
pub fn complete_demo(steps: &mut [DemoStep], grid_size: u32) -> ServiceResult<()> {
    let image_only = |s: &DemoStep| {
        matches!(
            s.observation,
            Observation::Grid {
                door_memory: None,
                ..
            }
        )
    };
    if !steps.iter().any(image_only) {
        return Ok(());
    }
    if let Some(i) = steps.iter().position(|s| !image_only(s)) {
        return Err(invalid(format!(
            "steps[{i}].observation: sends the agent's record while other steps send only the image; send the 147 image values for every step (the server computes the rest) or the record for every step"
        )));
    }
    let mut record = EpisodeRecord::start(grid_size)?;
    let mut executed = None;
    for (i, step) in steps.iter_mut().enumerate() {
        let Observation::Grid { image, .. } = step.observation else {
            unreachable!("checked: every step is a grid image")
        };
        step.observation = record.step(&format!("steps[{i}].observation"), executed, &image)?;
        executed = match &step.action {
            SkillAction::Discrete(a) => Some(*a as u32),
            SkillAction::Continuous(_) => None,
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Color, TaskSpec};

    #[test]
    fn states_round_trip_and_bad_ones_are_refused() {
        let keys = super::super::session_keys::SessionKeys::ephemeral().unwrap();
        let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
        let episode = spec.generate(3);
        let mut record = EpisodeRecord::start(0).unwrap();
        record.step("o", None, &episode.observe()).unwrap();
        record.returned(&SkillAction::Discrete(2));
        let bytes = keys.seal("t", 1, &record);
        assert!(bytes.len() < 1024, "{} bytes", bytes.len());
        assert_eq!(keys.open("t", &bytes).unwrap(), (1, record));
        for bad in [
            vec![],
            vec![2],
            bytes[..bytes.len() / 2].to_vec(),
            vec![2; 9000],
        ] {
            let e = keys.open("t", &bad).unwrap_err().to_string();
            assert!(e.starts_with("session_state: "), "{e}");
        }
        assert!(
            EpisodeRecord::start(40)
                .unwrap_err()
                .to_string()
                .starts_with("grid_size: ")
        );
    }

    /// A client that sends the record itself is never refused for actions the server cannot
    /// reckon; the record is only marked lost, and a later image-only step says so.
    #[test]
    fn a_record_lost_while_the_client_sends_it_refuses_only_image_steps() {
        let mut open = [0u8; OBS_LEN];
        for cell in open.chunks_mut(3) {
            cell[0] = 1;
        }
        let mut record = EpisodeRecord::start(5).unwrap();
        for _ in 0..6 {
            record.follow("o", None, &open);
            record.returned(&SkillAction::Discrete(2));
        }
        assert_eq!(record.lost_at, Some(3));
        let e = record.step("o", None, &open).unwrap_err().to_string();
        assert!(e.contains("record was lost at step 3"), "{e}");
    }
}
