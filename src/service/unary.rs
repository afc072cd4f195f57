//! The unary Act step: one observation through a task's controller, the episode's record
//! carried in the sealed `session_state` the client sends back (the server keeps nothing
//! between calls).

use super::acting::{ActInput, Decision, LiveController, StepValues, image_only};
use super::error::{ServiceError, ServiceResult, invalid};
use super::library::Library;
use super::names::check_optional_name;
use super::session::EpisodeRecord;
use super::session_keys::SessionKeys;
use std::future::Future;
use std::sync::Arc;

/// A unary Act request as the domain reads it.
#[derive(Clone, Copy, Debug)]
pub struct ActStep<'a> {
    pub task: &'a str,
    /// 0: the episode's route, else the live version.
    pub controller_version: u32,
    pub episode_id: &'a str,
    /// The sealed record of the episode so far (empty: none).
    pub session_state: &'a [u8],
    pub grid_size: u32,
    pub executed_action: Option<u32>,
    pub observation: Option<StepValues<'a>>,
}

/// What a step decided, by which controller, and (unary Act) the episode's record sealed
/// for the next step (empty when the skills read no record).
pub struct Acted {
    pub live: Arc<LiveController>,
    pub decision: Decision,
    pub session_state: Vec<u8>,
}

impl Library {
    /// A batch of `n` observations (ActBatch, ActSkill): at least one, at most `max_batch`.
    pub fn check_batch(&self, n: usize) -> ServiceResult<()> {
        if n == 0 {
            return Err(invalid("observations: at least one is needed"));
        }
        if n > self.limits.max_batch {
            return Err(ServiceError::ResourceExhausted(format!(
                "observations: {n} exceed the batch limit of {}",
                self.limits.max_batch
            )));
        }
        Ok(())
    }

    /// Unary Act: opens the step's `session_state`, picks its controller, decodes the step
    /// once (continuing the episode's record), has `decide` decide it (the server's slots and
    /// threads; its errors are the caller's `E`), and seals the record again.
    pub async fn act<E, F, Fut>(
        &self,
        keys: &Arc<SessionKeys>,
        step: ActStep<'_>,
        decide: F,
    ) -> Result<Acted, E>
    where
        E: From<ServiceError>,
        F: FnOnce(Arc<LiveController>, Vec<ActInput>) -> Fut,
        Fut: Future<Output = Result<Vec<Decision>, E>>,
    {
        let sealed = match step.session_state {
            [] => None,
            // A replica that saw a rotation before this one may have sealed it.
            state if self.store.is_shared() => {
                Some(keys.open_shared(&self.store, step.task, state).await?)
            }
            state => Some(keys.open(step.task, state)?),
        };
        let live = self.act_controller(&step, sealed.as_ref().map(|(v, _)| *v))?;
        let mut record = act_record(&live, &step, sealed.map(|(_, record)| record))?;
        let continued = record.as_mut().map(|rec| (rec, step.executed_action));
        let input = live.input("observation", step.observation, continued)?;
        let decision = decide(live.clone(), vec![input]).await?.remove(0);
        let session_state = match record {
            Some(mut record) => {
                record.returned(&decision.action);
                keys.seal(step.task, live.record.version, &record)
            }
            None => Vec::new(),
        };
        Ok(Acted {
            live,
            decision,
            session_state,
        })
    }

    /// The controller a unary Act step uses: the version its `session_state` was sealed for
    /// (an episode keeps its version, as in ActStream), else the one asked for, else the
    /// episode's route or the live one.
    fn act_controller(
        &self,
        step: &ActStep,
        sealed_for: Option<u32>,
    ) -> ServiceResult<Arc<LiveController>> {
        check_optional_name("episode_id", step.episode_id)?;
        if let Some(version) = sealed_for {
            if step.controller_version != 0 && step.controller_version != version {
                return Err(invalid(format!(
                    "session_state: sealed for controller version {version}, but controller_version asks for {}; an episode keeps its version (send none to start a new one)",
                    step.controller_version
                )));
            }
            return self.live_controller(step.task, version);
        }
        if step.controller_version == 0 && !step.episode_id.is_empty() {
            return self.episode_controller(step.task, step.episode_id.as_bytes());
        }
        self.live_controller(step.task, step.controller_version)
    }
}

/// The record a unary Act step continues: none when the skills read none or the client sends
/// the record itself; else the one opened from `session_state`, or a new episode's.
fn act_record(
    live: &LiveController,
    step: &ActStep,
    sealed: Option<EpisodeRecord>,
) -> ServiceResult<Option<EpisodeRecord>> {
    if !live.reads_record() {
        if sealed.is_some() {
            return Err(invalid(
                "session_state: the task's skills read no door memory or unseen cells, so Act keeps no session state; send none",
            ));
        }
        return Ok(None);
    }
    match sealed {
        Some(record) => Ok(Some(record)),
        None if !step.observation.is_some_and(|o| image_only(o.observation)) => Ok(None),
        None => EpisodeRecord::start(step.grid_size).map(Some),
    }
}
