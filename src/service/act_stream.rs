//! ActStream sessions: one client's stream of episodes. A session switches to the task's
//! current controller only at `episode_start` (and at the first message), so a refit never
//! changes the controller in the middle of an episode; each episode gets a fresh record when
//! the controller's skills read one, counts its episode_end for the version that acted, and
//! keeps what a takeover leaves for a correction demonstration.

use super::acting::{ActInput, Decision, LiveController, StepValues};
use super::corrections::CorrectionTracker;
use super::demos::RawStep;
use super::error::{ServiceError, ServiceResult, invalid, shown};
use super::library::Library;
use super::names::check_optional_name;
use super::session::EpisodeRecord;
use crate::policy::SkillAction;
use crate::records::outcomes::EpisodeReport;
use std::future::Future;
use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// One message of an ActStream as the domain reads it.
#[derive(Clone, Copy, Debug)]
pub struct StreamMessage<'a> {
    /// Empty: the session's task.
    pub task: &'a str,
    pub episode_id: &'a str,
    pub episode_start: bool,
    pub grid_size: u32,
    pub executed_action: Option<u32>,
    pub reward: Option<f32>,
    pub observation: Option<StepValues<'a>>,
    pub episode_end: Option<&'a EpisodeEnd>,
}

/// An episode_end message: the report, and the last step's reward and executed action (for
/// a correction demonstration).
#[derive(Clone, Debug)]
pub struct EpisodeEnd {
    pub report: EpisodeReport,
    pub reward: Option<f32>,
    pub executed_action: Option<u32>,
}

/// What one message got.
pub enum StreamReply {
    /// A step decided by the episode's controller.
    Acted {
        live: Arc<LiveController>,
        decision: Decision,
    },
    /// An episode_end counted.
    Ended(Ended),
}

/// An episode_end's answer.
pub struct Ended {
    pub controller_version: u32,
    pub recorded: bool,
    /// The correction demonstration the episode left: its id, or why it was not stored.
    pub correction: Option<Result<u64, String>>,
}

/// An ActStream session: no episode before its first message.
#[derive(Default)]
pub struct ActStream {
    episode: Option<Episode>,
}

/// The session's current episode: the task, its controller, and its record when the
/// controller's skills read one.
struct Episode {
    task: String,
    live: Arc<LiveController>,
    record: Option<EpisodeRecord>,
    /// The session's number on this server and its episodes so far.
    number: u64,
    episodes: u64,
    /// The client's id for the current episode (empty: none given).
    episode_id: String,
    /// Whether the current episode was closed by an episode_end message.
    ended: bool,
    /// What the episode keeps for a correction demonstration (none for continuous skills).
    corrections: Option<CorrectionTracker>,
}

/// ActStream sessions opened by this process.
static STREAM_SESSIONS: AtomicU64 = AtomicU64::new(0);

/// A random id for this server process, in the ids of episodes clients did not name.
fn boot_id() -> &'static str {
    static BOOT: OnceLock<String> = OnceLock::new();
    BOOT.get_or_init(|| {
        let mut bytes = [0u8; 8];
        if getrandom::fill(&mut bytes).is_err() {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default();
            bytes = (t.as_nanos() as u64 ^ u64::from(std::process::id())).to_be_bytes();
        }
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    })
}

/// What picks a new episode's version in a canary rollout: the client's episode id, else
/// the session's own numbering.
fn routing_key(number: u64, episodes: u64, client_id: &str) -> String {
    if client_id.is_empty() {
        format!("stream-{number}-episode-{episodes}")
    } else {
        client_id.to_string()
    }
}

/// A reward a client reports: finite and bounded.
pub fn finite_reward(field: &str, reward: Option<f32>) -> ServiceResult<()> {
    match reward {
        Some(r) if !crate::policy::within(r, crate::policy::MAX_ABS_REWARD) => {
            Err(invalid(format!(
                "{field}: {r} is not finite or beyond ±{:e}",
                crate::policy::MAX_ABS_REWARD
            )))
        }
        _ => Ok(()),
    }
}

impl ActStream {
    /// One message: an episode_end is counted; a step (switching episodes first when it
    /// starts one) is decoded once with the episode's record, decided by `decide` (the
    /// server's slots and threads; its errors are the caller's `E`) and remembered for the
    /// record and a correction.
    pub async fn step<E, F, Fut>(
        &mut self,
        lib: &Library,
        msg: StreamMessage<'_>,
        decide: F,
    ) -> Result<StreamReply, E>
    where
        E: From<ServiceError>,
        F: FnOnce(Arc<LiveController>, Vec<ActInput>) -> Fut,
        Fut: Future<Output = Result<Vec<Decision>, E>>,
    {
        check_optional_name("task", msg.task)?;
        check_optional_name("episode_id", msg.episode_id)?;
        if let Some(end) = msg.episode_end {
            let episode = self.episode.as_mut().ok_or_else(|| {
                invalid("episode_end: no episode is open; the first message must name the task and carry a step")
            })?;
            let ended = episode.end(lib, end, msg.observation.is_some()).await?;
            return Ok(StreamReply::Ended(ended));
        }
        let switch = match &self.episode {
            None => true,
            Some(e) => msg.episode_start || e.ended || (!msg.task.is_empty() && msg.task != e.task),
        };
        if !switch
            && let Some(e) = &self.episode
            && !msg.episode_id.is_empty()
            && msg.episode_id != e.episode_id
        {
            return Err(invalid(format!(
                "episode_id: {} is not the episode in progress; set episode_start to begin a new one",
                shown(msg.episode_id)
            ))
            .into());
        }
        if switch {
            self.begin(lib, &msg)?;
        }
        finite_reward("reward", msg.reward)?;
        let e = self.episode.as_mut().expect("an episode is open");
        let step = e.record.as_mut().map(|r| (r, msg.executed_action));
        let input = e.live.input("observation", msg.observation, step)?;
        let kept = e.corrections.is_some().then(|| RawStep {
            observation: input.observation.to_values(),
            minimal: input.minimal.clone(),
            features: input.features.clone(),
            action: 0,
            continuous_action: Vec::new(),
            reward: 0.0,
        });
        let decision = decide(e.live.clone(), vec![input]).await?.remove(0);
        if let Some(mut kept) = kept {
            match &decision.action {
                SkillAction::Discrete(a) => {
                    kept.action = *a as u32;
                    // At an episode's first message these refer to no step of it.
                    let (executed, reward) = if switch {
                        (None, None)
                    } else {
                        (msg.executed_action, msg.reward)
                    };
                    if let Some(t) = &mut e.corrections {
                        t.step(executed, reward, kept);
                    }
                }
                SkillAction::Continuous(_) => e.corrections = None,
            }
        }
        if let Some(record) = &mut e.record {
            record.returned(&decision.action);
        }
        Ok(StreamReply::Acted {
            live: e.live.clone(),
            decision,
        })
    }

    /// Starts the session's next episode (its first at the first message) with the task's
    /// controller for the episode's route.
    fn begin(&mut self, lib: &Library, msg: &StreamMessage) -> ServiceResult<()> {
        let task = if msg.task.is_empty() {
            self.episode
                .as_ref()
                .map(|e| e.task.clone())
                .ok_or_else(|| invalid("task: the first message must name the task"))?
        } else {
            msg.task.to_string()
        };
        let (number, episodes) = match &self.episode {
            Some(e) => (e.number, e.episodes + 1),
            None => (STREAM_SESSIONS.fetch_add(1, Ordering::Relaxed), 0),
        };
        let key = routing_key(number, episodes, msg.episode_id);
        let live = lib.episode_controller(&task, key.as_bytes())?;
        let record = if live.reads_record() {
            Some(EpisodeRecord::start(msg.grid_size)?)
        } else {
            None
        };
        self.episode = Some(Episode {
            task,
            live,
            record,
            number,
            episodes,
            episode_id: msg.episode_id.to_string(),
            ended: false,
            corrections: Some(CorrectionTracker::default()),
        });
        Ok(())
    }
}

impl Episode {
    /// The id an episode_end is counted under: the one given, else the episode's, else one
    /// unique to this server process (so a restart never makes a new episode look like a
    /// retry).
    fn report_id(&self, given: &str) -> ServiceResult<String> {
        if !given.is_empty() && !self.episode_id.is_empty() && given != self.episode_id {
            return Err(invalid(format!(
                "episode_end.episode_id: {} differs from the episode's id {} given at its start",
                shown(given),
                shown(&self.episode_id)
            )));
        }
        Ok(if !given.is_empty() {
            given.to_string()
        } else if !self.episode_id.is_empty() {
            self.episode_id.clone()
        } else {
            format!(
                "server-{}-stream-{}-episode-{}",
                boot_id(),
                self.number,
                self.episodes
            )
        })
    }

    /// Counts the episode_end for the version that acted in the episode, and stores the
    /// correction a successful episode's takeover left.
    async fn end(
        &mut self,
        lib: &Library,
        end: &EpisodeEnd,
        observation: bool,
    ) -> ServiceResult<Ended> {
        if observation {
            return Err(invalid(
                "observation: an episode_end message carries no observation; send the step before it",
            ));
        }
        if self.ended {
            return Err(invalid(
                "episode_end: no episode is open (the message after an episode_end starts the next one)",
            ));
        }
        let mut report = end.report.clone();
        report.episode_id = self.report_id(&end.report.episode_id)?;
        finite_reward("episode_end.reward", end.reward)?;
        let version = self.live.record.version;
        let counted = lib
            .report_episode(&self.task, version, &report, "episode_end.")
            .await?;
        self.ended = true;
        let kept = self
            .corrections
            .take()
            .and_then(|mut t| t.finish(end.executed_action, end.reward));
        let mut correction = None;
        if let (true, true, Some((first, steps))) = (report.success, counted.recorded, kept) {
            let description = format!(
                "correction: episode {} from its takeover at step {first}, {} steps, controller {version}",
                report.episode_id,
                steps.len()
            );
            correction = Some(
                match lib.add_correction(&self.task, description, steps).await {
                    Ok(demo) => Ok(demo.id),
                    Err(e) => {
                        tracing::info!(task = %self.task, error = %e, "a correction was not stored");
                        Err(e.to_string())
                    }
                },
            );
        }
        Ok(Ended {
            controller_version: version,
            recorded: counted.recorded,
            correction,
        })
    }
}
