//! The Acting service: unary, batched and streamed action queries.

use super::*;
use crate::env::OBS_LEN;
use crate::policy::SkillAction;
use crate::service::session::EpisodeRecord;

/// One ActStream session: the task, the controller of the current episode, and the
/// episode's record when the controller's skills read one.
struct Session {
    task: String,
    live: Arc<LiveController>,
    record: Option<EpisodeRecord>,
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
    convert::finite(&format!("{field}.minimal"), minimal).map_err(err)?;
    convert::finite(&format!("{field}.features"), features).map_err(err)?;
    Ok(ActInput {
        observation,
        minimal: minimal.clone(),
        features: features.clone(),
    })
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
/// the record itself; else the one in `session_state`, or a new episode's.
fn act_record(live: &LiveController, r: &pb::ActRequest) -> Result<Option<EpisodeRecord>, Status> {
    if !live.reads_record() {
        if !r.session_state.is_empty() {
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
    if r.session_state.is_empty() {
        if !image_only {
            return Ok(None);
        }
        return EpisodeRecord::start(r.grid_size).map(Some).map_err(err);
    }
    EpisodeRecord::decode(&r.session_state)
        .map(Some)
        .map_err(err)
}

/// Batches up to this many observations are decided on the async worker itself: a few tens
/// of microseconds of CPU, less than the hand-off to the blocking pool costs. Larger batches
/// go to the blocking pool so they cannot stall other requests.
const INLINE_ACT_BATCH: usize = 4;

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
            }
        })
        .collect()
}

impl Api {
    async fn decide(
        &self,
        live: Arc<LiveController>,
        inputs: Vec<ActInput>,
    ) -> Result<Vec<pb::ActResponse>, Status> {
        let _slot = self.act_slots.acquire().await?;
        if inputs.len() <= INLINE_ACT_BATCH {
            let decisions = live.decide(&inputs).map_err(err)?;
            return Ok(responses(&live, decisions));
        }
        tokio::task::spawn_blocking(move || {
            let decisions = live.decide(&inputs)?;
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
}

#[tonic::async_trait]
impl acting_server::Acting for Api {
    async fn act(&self, request: Request<pb::ActRequest>) -> Rpc<pb::ActResponse> {
        let started = Instant::now();
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let live = self.live(&r.task, r.controller_version)?;
        let mut record = act_record(&live, &r)?;
        let step = record.as_mut().map(|rec| (rec, r.executed_action));
        let input = act_input(&live, "observation", r.observation.as_ref(), step)?;
        let mut reply = self.decide(live, vec![input]).await?.remove(0);
        if let Some(mut record) = record {
            record.returned(&returned(&reply));
            reply.session_state = record.encode();
        }
        self.metrics.act_answered(ActRpc::Act, started);
        Ok(Response::new(reply))
    }

    async fn act_batch(&self, request: Request<pb::ActBatchRequest>) -> Rpc<pb::ActBatchResponse> {
        let started = Instant::now();
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        if r.observations.is_empty() {
            return Err(err(invalid("observations: at least one is needed")));
        }
        if r.observations.len() > self.lib.limits.max_batch {
            return Err(err(ServiceError::ResourceExhausted(format!(
                "observations: {} exceed the batch limit of {}",
                r.observations.len(),
                self.lib.limits.max_batch
            ))));
        }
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
                    let switch = match &session {
                        None => true,
                        Some(s) => {
                            msg.episode_start || (!msg.task.is_empty() && msg.task != s.task)
                        }
                    };
                    if switch {
                        let task = if msg.task.is_empty() {
                            session.as_ref().map(|s| s.task.clone()).ok_or_else(|| {
                                err(invalid("task: the first message must name the task"))
                            })?
                        } else {
                            msg.task.clone()
                        };
                        let live = api.live(&task, 0)?;
                        let record = if live.reads_record() {
                            Some(EpisodeRecord::start(msg.grid_size).map_err(err)?)
                        } else {
                            None
                        };
                        session = Some(Session { task, live, record });
                    }
                    let s = session.as_mut().expect("session set");
                    let step = s.record.as_mut().map(|r| (r, msg.executed_action));
                    let input = act_input(&s.live, "observation", msg.observation.as_ref(), step)?;
                    let reply = api.decide(s.live.clone(), vec![input]).await?.remove(0);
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

    async fn ping(&self, _request: Request<pb::PingRequest>) -> Rpc<pb::PingResponse> {
        Ok(Response::new(pb::PingResponse {}))
    }
}
