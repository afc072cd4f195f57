//! The Acting service: unary, batched and streamed action queries. The sessions, the
//! decoding and the records are the domain's (`service::acting`, `service::act_stream`);
//! here are the wire conversions, the acting slots and threads, and the metrics.

use super::*;
use crate::service::act_stream::{ActStream, EpisodeEnd, StreamMessage, StreamReply};
use crate::service::acting::StepValues;
use crate::service::unary::ActStep;

/// Batches up to this many observations are decided on the async worker itself: a few tens
/// of microseconds of CPU, less than the hand-off to the blocking pool costs. Larger batches
/// go to the blocking pool so they cannot stall other requests.
pub(super) const INLINE_ACT_BATCH: usize = 4;

fn step_values(o: &pb::Observation) -> StepValues<'_> {
    let pb::Observation {
        observation,
        minimal,
        features,
    } = o;
    StepValues {
        observation,
        minimal,
        features,
    }
}

fn response(live: &LiveController, d: Decision) -> pb::ActResponse {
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
}

impl Api {
    /// Decides a batch in an acting slot: on the async worker when it is small, else on the
    /// blocking pool.
    async fn decide(
        &self,
        live: Arc<LiveController>,
        inputs: Vec<ActInput>,
    ) -> Result<Vec<Decision>, Status> {
        let _slot = self.act_slots.acquire().await?;
        if inputs.len() <= INLINE_ACT_BATCH {
            return self.lib.decide(&live, &inputs).map_err(err);
        }
        let lib = self.lib.clone();
        tokio::task::spawn_blocking(move || lib.decide(&live, &inputs))
            .await
            .map_err(|e| Status::internal(format!("acting task failed: {e}")))?
            .map_err(err)
    }
}

#[tonic::async_trait]
impl acting_server::Acting for Api {
    async fn act(&self, request: Request<pb::ActRequest>) -> Rpc<pb::ActResponse> {
        let started = Instant::now();
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let step = ActStep {
            task: &r.task,
            controller_version: r.controller_version,
            episode_id: &r.episode_id,
            session_state: &r.session_state,
            grid_size: r.grid_size,
            executed_action: r.executed_action,
            observation: r.observation.as_ref().map(step_values),
        };
        let acted = self
            .lib
            .act(&self.session_keys, step, |live, inputs| {
                self.decide(live, inputs)
            })
            .await?;
        let mut reply = response(&acted.live, acted.decision);
        reply.session_state = acted.session_state;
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
        self.lib.check_batch(r.observations.len()).map_err(err)?;
        let live = self
            .lib
            .live_controller(&r.task, r.controller_version)
            .map_err(err)?;
        let obs = r
            .observations
            .iter()
            .enumerate()
            .map(|(i, o)| live.input(&format!("observations[{i}]"), Some(step_values(o)), None))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let decisions = self.decide(live.clone(), obs).await?;
        let actions = decisions.into_iter().map(|d| response(&live, d)).collect();
        self.metrics.act_answered(ActRpc::ActBatch, started);
        Ok(Response::new(pb::ActBatchResponse { actions }))
    }

    type ActStreamStream = BoxStream<pb::ActResponse>;

    /// One domain session (`service::act_stream`) per stream; a failed message ends it.
    async fn act_stream(
        &self,
        request: Request<Streaming<pb::ActStreamRequest>>,
    ) -> Rpc<Self::ActStreamStream> {
        let mut input = request.into_inner();
        let api = self.clone();
        let stream = async_stream(move |tx| async move {
            let mut session = ActStream::default();
            while let Some(msg) = api.closing.next(&mut input).await {
                let started = Instant::now();
                let reply = async {
                    let msg = msg.map_err(super::super::transport::request_status)?;
                    let end = msg.episode_end.as_ref().map(|e| EpisodeEnd {
                        report: convert::episode_report(e),
                        reward: e.reward,
                        executed_action: e.executed_action,
                    });
                    let step = StreamMessage {
                        task: &msg.task,
                        episode_id: &msg.episode_id,
                        episode_start: msg.episode_start,
                        grid_size: msg.grid_size,
                        executed_action: msg.executed_action,
                        reward: msg.reward,
                        observation: msg.observation.as_ref().map(step_values),
                        episode_end: end.as_ref(),
                    };
                    let decide = |live, inputs| api.decide(live, inputs);
                    Ok::<_, Status>(match session.step(&api.lib, step, decide).await? {
                        StreamReply::Acted { live, decision } => {
                            api.metrics.act_answered(ActRpc::ActStream, started);
                            response(&live, decision)
                        }
                        StreamReply::Ended(ended) => {
                            let (correction_demo_id, correction_refused) = match ended.correction {
                                Some(Ok(id)) => (id, String::new()),
                                Some(Err(why)) => (0, why),
                                None => (0, String::new()),
                            };
                            pb::ActResponse {
                                controller_version: ended.controller_version,
                                episode_recorded: ended.recorded,
                                correction_demo_id,
                                correction_refused,
                                ..Default::default()
                            }
                        }
                    })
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
