//! Thin tonic adapters: decode and validate requests, call the library, encode replies.
//! Request spans carry task and skill names, never payloads.

use super::convert;
use super::jobs::Jobs;
use super::metrics::ActRpc;
use crate::api::v1 as pb;
use crate::api::v1::{
    acting_server, demonstrations_server, fits_server, skills_server, tasks_server,
};
use crate::policy::Activation;
use crate::policy::sb3::{Sb3Policy, weights_from_sb3};
use crate::policy::skill::{weights_from_safetensors, weights_from_torch_sequential};
use crate::service::Library;
use crate::service::error::{ServiceError, invalid, shown};
use crate::service::library::{ActInput, Decision, LiveController, NewSkill};
use crate::service::names::{check_name, check_optional_name};
use crate::service::records::SkillRefRecord;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

type Rpc<T> = Result<Response<T>, Status>;
type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[derive(Clone)]
pub struct Api {
    pub lib: Arc<Library>,
    pub jobs: Arc<Jobs>,
    /// Bounds concurrent acting CPU work and its queue (`server::load`).
    pub act_slots: Arc<super::load::ActSlots>,
    /// Ends open streams at the shutdown deadline (`server::shutdown`).
    pub closing: super::shutdown::Closing,
    pub metrics: Arc<super::metrics::Metrics>,
}

fn err(e: ServiceError) -> Status {
    e.into()
}

/// Every name a request carries passes the one name rule before it is used or logged.
fn name(field: &str, value: &str) -> Result<(), Status> {
    check_name(field, value).map_err(err)
}

/// Records the task and skill a request concerns on its span (created per request in
/// `server::start`; payloads are never logged).
fn note_ids(task: &str, skill: &str) {
    let span = tracing::Span::current();
    if !task.is_empty() {
        span.record("task", task);
    }
    if !skill.is_empty() {
        span.record("skill", skill);
    }
}

// ---------------------------------------------------------------- skills

#[tonic::async_trait]
impl skills_server::Skills for Api {
    async fn put_skill(
        &self,
        request: Request<Streaming<pb::PutSkillRequest>>,
    ) -> Rpc<pb::SkillVersion> {
        let mut stream = request.into_inner();
        let mut manifest: Option<pb::SkillManifest> = None;
        let mut weights = Vec::new();
        while let Some(msg) = self.closing.next(&mut stream).await {
            let msg = msg.map_err(super::transport::request_status)?;
            if let Some(m) = msg.manifest {
                if manifest.is_some() {
                    return Err(err(invalid(
                        "manifest: sent twice; send it in the first message only",
                    )));
                }
                manifest = Some(m);
            } else if manifest.is_none() {
                return Err(err(invalid(
                    "manifest: the first message must carry the manifest",
                )));
            }
            weights.extend_from_slice(&msg.weights_chunk);
            if weights.len() as u64 > self.lib.limits.max_weights_bytes {
                return Err(err(ServiceError::ResourceExhausted(format!(
                    "weights_chunk: more than {} bytes of weights",
                    self.lib.limits.max_weights_bytes
                ))));
            }
        }
        let m = manifest.ok_or_else(|| err(invalid("manifest: the stream was empty")))?;
        name("manifest.name", &m.name)?;
        note_ids("", &m.name);
        if m.weights_sha256.is_empty() {
            return Err(err(invalid(
                "manifest.weights_sha256: required (hex SHA-256 of the weights bytes)",
            )));
        }
        let actual = crate::policy::skill::sha256_hex(&weights);
        if !actual.eq_ignore_ascii_case(&m.weights_sha256) {
            return Err(err(invalid(format!(
                "manifest.weights_sha256: {} does not match the uploaded weights ({actual}, {} bytes)",
                shown(&m.weights_sha256),
                weights.len()
            ))));
        }
        let decoded = match pb::WeightsFormat::try_from(m.weights_format) {
            Ok(pb::WeightsFormat::FirlSafetensors) => {
                weights_from_safetensors(&weights).map(|l| (l, None))
            }
            Ok(pb::WeightsFormat::TorchSequentialSafetensors) => {
                weights_from_torch_sequential(&weights).map(|l| (l, None))
            }
            Ok(pb::WeightsFormat::Sb3PolicySafetensors) => {
                weights_from_sb3(&weights).map(|(l, p)| (l, Some(p)))
            }
            _ => {
                return Err(err(invalid(
                    "manifest.weights_format: choose FIRL_SAFETENSORS, TORCH_SEQUENTIAL_SAFETENSORS or SB3_POLICY_SAFETENSORS",
                )));
            }
        };
        let (layers, sb3) = decoded.map_err(|e| err(invalid(format!("weights_chunk: {e:#}"))))?;
        let default_activation = sb3.map_or(Activation::Tanh, Sb3Policy::default_activation);
        let action = convert::parse_action_spec(m.action.as_ref()).map_err(err)?;
        if let Some(policy) = sb3 {
            convert::check_sb3_action(policy, &action).map_err(err)?;
        }
        let new = NewSkill {
            name: m.name.clone(),
            description: m.description.clone(),
            labels: m.labels.clone().into_iter().collect(),
            observation: convert::observation_spec(m.observation.as_ref()).map_err(err)?,
            action,
            network: convert::network(m.network.as_ref(), &layers, default_activation)
                .map_err(err)?,
            weights: layers,
            breaking_change: m.breaking_change,
        };
        let record = self.lib.put_skill(new).await.map_err(err)?;
        self.jobs.skill_changed(&record.name).await.map_err(err)?;
        Ok(Response::new(convert::skill_version(&record)))
    }

    async fn get_skill(&self, request: Request<pb::GetSkillRequest>) -> Rpc<pb::GetSkillResponse> {
        let r = request.into_inner();
        name("name", &r.name)?;
        note_ids("", &r.name);
        let record = self.lib.skill_version(&r.name, r.version).map_err(err)?;
        let weights = if r.include_weights {
            self.lib.skill_weights(&record).map_err(err)?
        } else {
            Vec::new()
        };
        Ok(Response::new(pb::GetSkillResponse {
            skill: Some(convert::skill_version(&record)),
            weights,
        }))
    }

    async fn list_skills(
        &self,
        request: Request<pb::ListSkillsRequest>,
    ) -> Rpc<pb::ListSkillsResponse> {
        let r = request.into_inner();
        let limit = if r.page_size == 0 {
            100
        } else {
            r.page_size.min(1000) as usize
        };
        check_optional_name("page_token", &r.page_token).map_err(err)?;
        let labels = r.label_filter.into_iter().collect();
        let (skills, next) = self
            .lib
            .list_skills(&labels, &r.page_token, limit)
            .map_err(err)?;
        Ok(Response::new(pb::ListSkillsResponse {
            skills: skills.iter().map(convert::skill_version).collect(),
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn list_skill_versions(
        &self,
        request: Request<pb::ListSkillVersionsRequest>,
    ) -> Rpc<pb::ListSkillVersionsResponse> {
        let r = request.into_inner();
        name("name", &r.name)?;
        let versions = self.lib.skill_versions(&r.name).map_err(err)?;
        Ok(Response::new(pb::ListSkillVersionsResponse {
            versions: versions.iter().map(convert::skill_version).collect(),
        }))
    }

    async fn deprecate_skill_version(
        &self,
        request: Request<pb::DeprecateSkillVersionRequest>,
    ) -> Rpc<pb::SkillVersion> {
        let r = request.into_inner();
        name("name", &r.name)?;
        note_ids("", &r.name);
        let record = self.lib.deprecate(&r.name, r.version).await.map_err(err)?;
        Ok(Response::new(convert::skill_version(&record)))
    }
}

// ---------------------------------------------------------------- tasks

#[tonic::async_trait]
impl tasks_server::Tasks for Api {
    async fn create_task(&self, request: Request<pb::CreateTaskRequest>) -> Rpc<pb::Task> {
        let spec = request
            .into_inner()
            .spec
            .ok_or_else(|| err(invalid("spec: required")))?;
        name("spec.name", &spec.name)?;
        note_ids(&spec.name, "");
        let record = convert::task_record(&spec).map_err(err)?;
        let task = self.lib.create_task(record).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn get_task(&self, request: Request<pb::GetTaskRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("name", &r.name)?;
        let task = self.lib.task(&r.name).map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn list_tasks(
        &self,
        request: Request<pb::ListTasksRequest>,
    ) -> Rpc<pb::ListTasksResponse> {
        let r = request.into_inner();
        check_optional_name("page_token", &r.page_token).map_err(err)?;
        let limit = if r.page_size == 0 {
            100
        } else {
            r.page_size.min(1000) as usize
        };
        let all = self.lib.list_tasks().map_err(err)?;
        let rest: Vec<_> = all
            .into_iter()
            .filter(|t| r.page_token.is_empty() || t.name > r.page_token)
            .collect();
        let next = if rest.len() > limit {
            rest[limit - 1].name.clone()
        } else {
            String::new()
        };
        Ok(Response::new(pb::ListTasksResponse {
            tasks: rest.iter().take(limit).map(convert::task).collect(),
            next_page_token: next,
        }))
    }

    async fn update_pool(&self, request: Request<pb::UpdatePoolRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let pool: Vec<SkillRefRecord> = r.pool.iter().map(convert::skill_ref).collect();
        let task = self.lib.update_pool(&r.task, pool).await.map_err(err)?;
        self.jobs.pool_changed(&task).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn get_controller(
        &self,
        request: Request<pb::GetControllerRequest>,
    ) -> Rpc<pb::Controller> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let c = self
            .lib
            .controller_record(&r.task, r.version)
            .map_err(err)?;
        Ok(Response::new(convert::controller(&c)))
    }
}

// ---------------------------------------------------------------- demonstrations

#[tonic::async_trait]
impl demonstrations_server::Demonstrations for Api {
    async fn upload_demonstration(
        &self,
        request: Request<Streaming<pb::UploadDemonstrationRequest>>,
    ) -> Rpc<pb::Demonstration> {
        let mut stream = request.into_inner();
        let mut header: Option<pb::DemoHeader> = None;
        let mut steps = Vec::new();
        while let Some(msg) = self.closing.next(&mut stream).await {
            let msg = msg.map_err(super::transport::request_status)?;
            if let Some(h) = msg.header {
                if header.is_some() {
                    return Err(err(invalid("header: sent twice")));
                }
                header = Some(h);
            } else if header.is_none() {
                return Err(err(invalid(
                    "header: the first message must carry the header",
                )));
            }
            for s in &msg.steps {
                if steps.len() >= self.lib.limits.max_demo_steps {
                    return Err(err(ServiceError::ResourceExhausted(format!(
                        "steps: more than {} steps",
                        self.lib.limits.max_demo_steps
                    ))));
                }
                steps.push(convert::raw_step(s));
            }
        }
        let h = header.ok_or_else(|| err(invalid("header: the stream was empty")))?;
        name("header.task", &h.task)?;
        note_ids(&h.task, "");
        let record = self
            .lib
            .add_demo(&h.task, h.description, h.feature_names, steps)
            .await
            .map_err(err)?;
        Ok(Response::new(convert::demo(&record)))
    }

    async fn list_demonstrations(
        &self,
        request: Request<pb::ListDemonstrationsRequest>,
    ) -> Rpc<pb::ListDemonstrationsResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        let demos = self.lib.demos(&r.task).map_err(err)?;
        Ok(Response::new(pb::ListDemonstrationsResponse {
            demonstrations: demos.iter().map(convert::demo).collect(),
        }))
    }

    async fn delete_demonstration(
        &self,
        request: Request<pb::DeleteDemonstrationRequest>,
    ) -> Rpc<pb::DeleteDemonstrationResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        self.lib.delete_demo(&r.task, r.id).await.map_err(err)?;
        Ok(Response::new(pb::DeleteDemonstrationResponse {}))
    }
}

// ---------------------------------------------------------------- fits

#[tonic::async_trait]
impl fits_server::Fits for Api {
    async fn start_fit(&self, request: Request<pb::StartFitRequest>) -> Rpc<pb::Job> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let job = self.jobs.start(&r.task, "user").await.map_err(err)?;
        Ok(Response::new(convert::job(&job)))
    }

    async fn get_job(&self, request: Request<pb::GetJobRequest>) -> Rpc<pb::Job> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        Ok(Response::new(convert::job(
            &self.jobs.get(id).map_err(err)?,
        )))
    }

    async fn list_jobs(&self, request: Request<pb::ListJobsRequest>) -> Rpc<pb::ListJobsResponse> {
        let r = request.into_inner();
        check_optional_name("task", &r.task).map_err(err)?;
        let jobs = self.jobs.list(&r.task).map_err(err)?;
        Ok(Response::new(pb::ListJobsResponse {
            jobs: jobs.iter().map(convert::job).collect(),
        }))
    }

    type WatchJobStream = BoxStream<pb::Job>;

    async fn watch_job(&self, request: Request<pb::GetJobRequest>) -> Rpc<Self::WatchJobStream> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        let mut rx = self.jobs.watch(id).map_err(err)?;
        let (jobs, closing) = (self.jobs.clone(), self.closing.clone());
        let stream = async_stream(move |tx| async move {
            loop {
                let current = rx.borrow_and_update().clone();
                if tx.send(Ok(convert::job(&current))).await.is_err() {
                    return;
                }
                if current.state.is_final() {
                    return;
                }
                let changed = tokio::select! {
                    changed = rx.changed() => changed.is_ok(),
                    _ = closing.closed() => {
                        let _ = tx.send(Err(super::shutdown::shutting_down())).await;
                        return;
                    }
                };
                if !changed {
                    // The sender went away: report the stored state, final unless a shutdown
                    // put the job back in the queue.
                    if let Ok(j) = jobs.get(id) {
                        let _ = tx.send(Ok(convert::job(&j))).await;
                        if !j.state.is_final() {
                            let _ = tx.send(Err(super::shutdown::shutting_down())).await;
                        }
                    }
                    return;
                }
            }
        });
        Ok(Response::new(stream))
    }

    async fn cancel_job(&self, request: Request<pb::CancelJobRequest>) -> Rpc<pb::Job> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        Ok(Response::new(convert::job(
            &self.jobs.cancel(id).await.map_err(err)?,
        )))
    }
}

/// A response stream fed by a task through a bounded channel.
fn async_stream<T, F, Fut>(body: F) -> BoxStream<T>
where
    T: Send + 'static,
    F: FnOnce(tokio::sync::mpsc::Sender<Result<T, Status>>) -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    tokio::spawn(body(tx));
    Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))
}

// ---------------------------------------------------------------- acting

/// Decodes one step by what the controller's skills read.
fn act_input(
    live: &LiveController,
    field: &str,
    o: Option<&pb::Observation>,
) -> Result<ActInput, Status> {
    let pb::Observation {
        observation,
        minimal,
        features,
    } = o.ok_or_else(|| err(invalid(format!("{field}: required"))))?;
    let observation = live
        .decode(&format!("{field}.observation"), observation)
        .map_err(err)?;
    convert::finite(&format!("{field}.minimal"), minimal).map_err(err)?;
    convert::finite(&format!("{field}.features"), features).map_err(err)?;
    Ok(ActInput {
        observation,
        minimal: minimal.clone(),
        features: features.clone(),
    })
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
        let input = act_input(&live, "observation", r.observation.as_ref())?;
        let mut out = self.decide(live, vec![input]).await?;
        self.metrics.act_answered(ActRpc::Act, started);
        Ok(Response::new(out.remove(0)))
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
            .map(|(i, o)| act_input(&live, &format!("observations[{i}]"), Some(o)))
            .collect::<Result<Vec<_>, _>>()?;
        let actions = self.decide(live, obs).await?;
        self.metrics.act_answered(ActRpc::ActBatch, started);
        Ok(Response::new(pb::ActBatchResponse { actions }))
    }

    type ActStreamStream = BoxStream<pb::ActResponse>;

    /// Sessions switch to the task's current controller only at `episode_start` (and at the
    /// first message), so a refit never changes the controller in the middle of an episode.
    async fn act_stream(
        &self,
        request: Request<Streaming<pb::ActStreamRequest>>,
    ) -> Rpc<Self::ActStreamStream> {
        let mut input = request.into_inner();
        let api = self.clone();
        let stream = async_stream(move |tx| async move {
            let mut session: Option<(String, Arc<LiveController>)> = None;
            while let Some(msg) = api.closing.next(&mut input).await {
                let started = Instant::now();
                let reply = async {
                    let msg = msg.map_err(super::transport::request_status)?;
                    check_optional_name("task", &msg.task).map_err(err)?;
                    let switch = match &session {
                        None => true,
                        Some((task, _)) => {
                            msg.episode_start || (!msg.task.is_empty() && msg.task != *task)
                        }
                    };
                    if switch {
                        let task = if msg.task.is_empty() {
                            session.as_ref().map(|s| s.0.clone()).ok_or_else(|| {
                                err(invalid("task: the first message must name the task"))
                            })?
                        } else {
                            msg.task.clone()
                        };
                        let live = api.live(&task, 0)?;
                        session = Some((task, live));
                    }
                    let live = session.as_ref().expect("session set").1.clone();
                    let input = act_input(&live, "observation", msg.observation.as_ref())?;
                    let mut out = api.decide(live, vec![input]).await?;
                    api.metrics.act_answered(ActRpc::ActStream, started);
                    Ok::<_, Status>(out.remove(0))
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
