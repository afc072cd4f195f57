//! The Acting service: unary, batched and streamed action queries.

use super::*;
use crate::env::OBS_LEN;
use crate::policy::SkillAction;
use crate::service::corrections::CorrectionTracker;
use crate::service::demos::check_step_values;
use crate::service::library::RawStep;
use crate::service::session::EpisodeRecord;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// One ActStream session: the task, the controller of the current episode, and the
/// episode's record when the controller's skills read one.
struct Session {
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

/// What picks a new episode's version in a canary rollout: the client's episode id, else
/// the session's own numbering.
fn routing_key(number: u64, episodes: u64, client_id: &str) -> String {
    if client_id.is_empty() {
        format!("stream-{number}-episode-{episodes}")
    } else {
        client_id.to_string()
    }
}

impl Session {
    /// The id an episode_end is counted under: the one given, else the episode's, else one
    /// unique to this server process (so a restart never makes a new episode look like a
    /// retry).
    fn report_id(&self, given: &str) -> Result<String, Status> {
        if !given.is_empty() && !self.episode_id.is_empty() && given != self.episode_id {
            return Err(err(invalid(format!(
                "episode_end.episode_id: {} differs from the episode's id {} given at its start",
                shown(given),
                shown(&self.episode_id)
            ))));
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

/// Decodes one step by what the controller's skills read; with the episode's `record`, an
/// image alone gets the record's door memory and unseen-cell counts.
fn act_input(
    live: &LiveController,
    field: &str,
    o: Option<&pb::Observation>,
    record: Option<(&mut EpisodeRecord, Option<u32>)>,
) -> Result<ActInput, Status> {
    let pb::Observation {
        observation,
        minimal,
        features,
    } = o.ok_or_else(|| err(invalid(format!("{field}: required"))))?;
    let values_field = format!("{field}.observation");
    let observation = match record {
        Some((record, executed)) => live.decode_step(&values_field, observation, record, executed),
        None => live.decode(&values_field, observation),
    }
    .map_err(err)?;
    check_step_values(&format!("{field}.minimal"), minimal).map_err(err)?;
    check_step_values(&format!("{field}.features"), features).map_err(err)?;
    Ok(ActInput {
        observation,
        minimal: minimal.clone(),
        features: features.clone(),
    })
}

fn finite_reward(field: &str, reward: Option<f32>) -> Result<(), Status> {
    match reward {
        Some(r) if !crate::policy::within(r, crate::policy::MAX_ABS_REWARD) => {
            Err(err(invalid(format!(
                "{field}: {r} is not finite or beyond ±{:e}",
                crate::policy::MAX_ABS_REWARD
            ))))
        }
        _ => Ok(()),
    }
}

/// The discrete action a reply returned, as the next step's record folds it in.
fn returned(reply: &pb::ActResponse) -> SkillAction {
    if reply.continuous_action.is_empty() {
        SkillAction::Discrete(reply.action as usize)
    } else {
        SkillAction::Continuous(reply.continuous_action.clone())
    }
}

/// The record a unary Act step continues: none when the skills read none or the client sends
/// the record itself; else the one opened from `session_state`, or a new episode's.
fn act_record(
    live: &LiveController,
    r: &pb::ActRequest,
    sealed: Option<EpisodeRecord>,
) -> Result<Option<EpisodeRecord>, Status> {
    if !live.reads_record() {
        if sealed.is_some() {
            return Err(err(invalid(
                "session_state: the task's skills read no door memory or unseen cells, so Act keeps no session state; send none",
            )));
        }
        return Ok(None);
    }
    let image_only = r
        .observation
        .as_ref()
        .is_some_and(|o| o.observation.len() == OBS_LEN);
    match sealed {
        Some(record) => Ok(Some(record)),
        None if !image_only => Ok(None),
        None => EpisodeRecord::start(r.grid_size).map(Some).map_err(err),
    }
}

/// Batches up to this many observations are decided on the async worker itself: a few tens
/// of microseconds of CPU, less than the hand-off to the blocking pool costs. Larger batches
/// go to the blocking pool so they cannot stall other requests.
pub(super) const INLINE_ACT_BATCH: usize = 4;

fn responses(live: &LiveController, decisions: Vec<Decision>) -> Vec<pb::ActResponse> {
    decisions
        .into_iter()
        .map(|d| {
            let (action, continuous_action) = d.action.into_wire();
            pb::ActResponse {
                action,
                continuous_action,
                skill: Some(convert::pb_skill_ref(&live.record.skills[d.skill])),
                weights: d.weights,
                controller_version: live.record.version,
                session_state: Vec::new(),
                ..Default::default()
            }
        })
        .collect()
}

impl Api {
    /// A batch of `n` observations (ActBatch, ActSkill): at least one, at most `max_batch`.
    pub(super) fn check_batch(&self, n: usize) -> Result<(), Status> {
        if n == 0 {
            return Err(err(invalid("observations: at least one is needed")));
        }
        if n > self.lib.limits.max_batch {
            return Err(err(ServiceError::ResourceExhausted(format!(
                "observations: {n} exceed the batch limit of {}",
                self.lib.limits.max_batch
            ))));
        }
        Ok(())
    }

    async fn decide(
        &self,
        live: Arc<LiveController>,
        inputs: Vec<ActInput>,
    ) -> Result<Vec<pb::ActResponse>, Status> {
        let _slot = self.act_slots.acquire().await?;
        if inputs.len() <= INLINE_ACT_BATCH {
            let decisions = self.lib.decide(&live, &inputs).map_err(err)?;
            return Ok(responses(&live, decisions));
        }
        let lib = self.lib.clone();
        tokio::task::spawn_blocking(move || {
            let decisions = lib.decide(&live, &inputs)?;
            Ok::<_, ServiceError>(responses(&live, decisions))
        })
        .await
        .map_err(|e| Status::internal(format!("acting task failed: {e}")))?
        .map_err(err)
    }

    fn live(&self, task: &str, version: u32) -> Result<Arc<LiveController>, Status> {
        let lib = self.lib.clone();
        lib.live_controller(task, version).map_err(err)
    }

    /// The controller an Act step uses: a named version, else (with an episode id) the
    /// episode's version in a canary rollout, else the live one.
    /// The controller a unary Act step uses: the version its `session_state` was sealed for
    /// (an episode keeps its version, as in ActStream), else the one asked for, else the
    /// episode's route or the live one.
    fn act_controller(
        &self,
        r: &pb::ActRequest,
        sealed_for: Option<u32>,
    ) -> Result<Arc<LiveController>, Status> {
        check_optional_name("episode_id", &r.episode_id).map_err(err)?;
        if let Some(version) = sealed_for {
            if r.controller_version != 0 && r.controller_version != version {
                return Err(err(invalid(format!(
                    "session_state: sealed for controller version {version}, but controller_version asks for {}; an episode keeps its version (send none to start a new one)",
                    r.controller_version
                ))));
            }
            return self.live(&r.task, version);
        }
        if r.controller_version == 0 && !r.episode_id.is_empty() {
            return self
                .lib
                .episode_controller(&r.task, r.episode_id.as_bytes())
                .map_err(err);
        }
        self.live(&r.task, r.controller_version)
    }

    /// Counts an ActStream session's episode_end for the version that acted in it.
    async fn end_episode(
        &self,
        s: &mut Session,
        end: &pb::EpisodeEnd,
        observation: bool,
    ) -> Result<pb::ActResponse, Status> {
        if observation {
            return Err(err(invalid(
                "observation: an episode_end message carries no observation; send the step before it",
            )));
        }
        if s.ended {
            return Err(err(invalid(
                "episode_end: no episode is open (the message after an episode_end starts the next one)",
            )));
        }
        let mut report = convert::episode_report(end);
        report.episode_id = s.report_id(&end.episode_id)?;
        finite_reward("episode_end.reward", end.reward)?;
        let version = s.live.record.version;
        let counted = self
            .lib
            .report_episode(&s.task, version, &report, "episode_end.")
            .await
            .map_err(err)?;
        s.ended = true;
        let mut reply = pb::ActResponse {
            controller_version: version,
            episode_recorded: counted.recorded,
            ..Default::default()
        };
        let kept = s
            .corrections
            .take()
            .and_then(|mut t| t.finish(end.executed_action, end.reward));
        if let (true, true, Some((first, steps))) = (report.success, counted.recorded, kept) {
            let description = format!(
                "correction: episode {} from its takeover at step {first}, {} steps, controller {version}",
                report.episode_id,
                steps.len()
            );
            match self.lib.add_correction(&s.task, description, steps).await {
                Ok(demo) => reply.correction_demo_id = demo.id,
                Err(e) => {
                    tracing::info!(task = %s.task, error = %e, "a correction was not stored");
                    reply.correction_refused = e.to_string();
                }
            }
        }
        Ok(reply)
    }
}

#[tonic::async_trait]
impl acting_server::Acting for Api {
    async fn act(&self, request: Request<pb::ActRequest>) -> Rpc<pb::ActResponse> {
        let started = Instant::now();
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let sealed = if r.session_state.is_empty() {
            None
        } else {
            Some(
                self.session_keys
                    .open(&r.task, &r.session_state)
                    .map_err(err)?,
            )
        };
        let live = self.act_controller(&r, sealed.as_ref().map(|(v, _)| *v))?;
        let mut record = act_record(&live, &r, sealed.map(|(_, record)| record))?;
        let step = record.as_mut().map(|rec| (rec, r.executed_action));
        let input = act_input(&live, "observation", r.observation.as_ref(), step)?;
        let mut reply = self.decide(live, vec![input]).await?.remove(0);
        if let Some(mut record) = record {
            record.returned(&returned(&reply));
            reply.session_state =
                self.session_keys
                    .seal(&r.task, reply.controller_version, &record);
        }
        self.metrics.act_answered(ActRpc::Act, started);
        Ok(Response::new(reply))
    }

    async fn act_skill(&self, request: Request<pb::ActSkillRequest>) -> Rpc<pb::ActSkillResponse> {
        self.act_one_skill(request).await
    }

    async fn act_batch(&self, request: Request<pb::ActBatchRequest>) -> Rpc<pb::ActBatchResponse> {
        let started = Instant::now();
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        self.check_batch(r.observations.len())?;
        let live = self.live(&r.task, r.controller_version)?;
        let obs = r
            .observations
            .iter()
            .enumerate()
            .map(|(i, o)| act_input(&live, &format!("observations[{i}]"), Some(o), None))
            .collect::<Result<Vec<_>, _>>()?;
        let actions = self.decide(live, obs).await?;
        self.metrics.act_answered(ActRpc::ActBatch, started);
        Ok(Response::new(pb::ActBatchResponse { actions }))
    }

    type ActStreamStream = BoxStream<pb::ActResponse>;

    /// Sessions switch to the task's current controller only at `episode_start` (and at the
    /// first message), so a refit never changes the controller in the middle of an episode;
    /// each episode gets a fresh record when the controller's skills read one.
    async fn act_stream(
        &self,
        request: Request<Streaming<pb::ActStreamRequest>>,
    ) -> Rpc<Self::ActStreamStream> {
        let mut input = request.into_inner();
        let api = self.clone();
        let stream = async_stream(move |tx| async move {
            let mut session: Option<Session> = None;
            while let Some(msg) = api.closing.next(&mut input).await {
                let started = Instant::now();
                let reply = async {
                    let msg = msg.map_err(super::super::transport::request_status)?;
                    check_optional_name("task", &msg.task).map_err(err)?;
                    check_optional_name("episode_id", &msg.episode_id).map_err(err)?;
                    if let Some(end) = &msg.episode_end {
                        let s = session.as_mut().ok_or_else(|| {
                            err(invalid("episode_end: no episode is open; the first message must name the task and carry a step"))
                        })?;
                        return api.end_episode(s, end, msg.observation.is_some()).await;
                    }
                    let switch = match &session {
                        None => true,
                        Some(s) => {
                            msg.episode_start
                                || s.ended
                                || (!msg.task.is_empty() && msg.task != s.task)
                        }
                    };
                    if !switch
                        && let Some(s) = &session
                        && !msg.episode_id.is_empty()
                        && msg.episode_id != s.episode_id
                    {
                        return Err(err(invalid(format!(
                            "episode_id: {} is not the episode in progress; set episode_start to begin a new one",
                            shown(&msg.episode_id)
                        ))));
                    }
                    if switch {
                        let task = if msg.task.is_empty() {
                            session.as_ref().map(|s| s.task.clone()).ok_or_else(|| {
                                err(invalid("task: the first message must name the task"))
                            })?
                        } else {
                            msg.task.clone()
                        };
                        let (number, episodes) = match &session {
                            Some(s) => (s.number, s.episodes + 1),
                            None => (STREAM_SESSIONS.fetch_add(1, Ordering::Relaxed), 0),
                        };
                        let key = routing_key(number, episodes, &msg.episode_id);
                        let live = api
                            .lib
                            .episode_controller(&task, key.as_bytes())
                            .map_err(err)?;
                        let record = if live.reads_record() {
                            Some(EpisodeRecord::start(msg.grid_size).map_err(err)?)
                        } else {
                            None
                        };
                        session = Some(Session {
                            task,
                            live,
                            record,
                            number,
                            episodes,
                            episode_id: msg.episode_id.clone(),
                            ended: false,
                            corrections: Some(CorrectionTracker::default()),
                        });
                    }
                    finite_reward("reward", msg.reward)?;
                    let s = session.as_mut().expect("session set");
                    let step = s.record.as_mut().map(|r| (r, msg.executed_action));
                    let input = act_input(&s.live, "observation", msg.observation.as_ref(), step)?;
                    let kept = s.corrections.is_some().then(|| RawStep {
                        observation: input.observation.to_values(),
                        minimal: input.minimal.clone(),
                        features: input.features.clone(),
                        action: 0,
                        continuous_action: Vec::new(),
                        reward: 0.0,
                    });
                    let reply = api.decide(s.live.clone(), vec![input]).await?.remove(0);
                    if let Some(mut kept) = kept {
                        if reply.continuous_action.is_empty() {
                            kept.action = reply.action;
                            // At an episode's first message these refer to no step of it.
                            let (executed, reward) = if switch {
                                (None, None)
                            } else {
                                (msg.executed_action, msg.reward)
                            };
                            if let Some(t) = &mut s.corrections {
                                t.step(executed, reward, kept);
                            }
                        } else {
                            s.corrections = None;
                        }
                    }
                    if let Some(record) = &mut s.record {
                        record.returned(&returned(&reply));
                    }
                    api.metrics.act_answered(ActRpc::ActStream, started);
                    Ok::<_, Status>(reply)
                }
                .await;
                let failed = reply.is_err();
                if tx.send(reply).await.is_err() || failed {
                    return;
                }
            }
        });
        Ok(Response::new(stream))
    }

    async fn report_episode(
        &self,
        request: Request<pb::ReportEpisodeRequest>,
    ) -> Rpc<pb::ReportEpisodeResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let end = r
            .episode
            .as_ref()
            .ok_or_else(|| err(invalid("episode: required")))?;
        let counted = self
            .lib
            .report_episode(
                &r.task,
                r.controller_version,
                &convert::episode_report(end),
                "episode.",
            )
            .await
            .map_err(err)?;
        Ok(Response::new(pb::ReportEpisodeResponse {
            recorded: counted.recorded,
            stats: Some(convert::episode_stats(&counted.counts)),
        }))
    }

    async fn ping(&self, _request: Request<pb::PingRequest>) -> Rpc<pb::PingResponse> {
        Ok(Response::new(pb::PingResponse {}))
    }
}
