//! `firl teach`'s server calls, run on a tokio runtime beside the terminal loop: each reports
//! back through a channel, so the screen keeps drawing while a fit runs.

use super::app::FitView;
use crate::api::v1 as pb;
use crate::client::{Client, Connect, builtin_pool};
use crate::demo::Demonstration;
use crate::env::TaskSpec;
use crate::render::play::Frame;
use anyhow::{Context, Result};
use std::sync::mpsc::Sender;

/// What a server call reports.
pub enum Report {
    /// A line for the status bar (progress of a longer call).
    Status(String),
    /// Demonstrations now on the server (in `kept` order), and the line to show.
    Uploaded {
        count: usize,
        message: String,
    },
    Fit(FitView),
    /// The fitted agent's episode, to be shown a frame at a time.
    Replay {
        seed: u64,
        frames: Vec<Frame>,
    },
    /// The call failed; the message names what and why.
    Failed(String),
    /// The call ended (after any of the above).
    Done,
}

/// Where the server is and which task the demonstrations teach.
#[derive(Clone)]
pub struct Remote {
    pub connect: Connect,
    pub task: String,
    /// Create the task over the built-in pool when the server has none of that name.
    pub create_task: bool,
}

impl Remote {
    async fn client(&self) -> Result<Client> {
        Client::connect_with(&self.connect).await
    }

    /// Runs `job` on `rt`, reporting its error (if any) and then `Done` on `tx`.
    pub fn spawn<F, Fut>(&self, rt: &tokio::runtime::Runtime, tx: Sender<Report>, job: F)
    where
        F: FnOnce(Remote, Sender<Report>) -> Fut + Send + 'static,
        Fut: std::future::Future<Output = Result<()>> + Send + 'static,
    {
        let remote = self.clone();
        rt.spawn(async move {
            if let Err(e) = job(remote, tx.clone()).await {
                let _ = tx.send(Report::Failed(format!("{e:#}")));
            }
            let _ = tx.send(Report::Done);
        });
    }

    /// Creates the task if asked and absent, then uploads `demos` one by one.
    pub async fn upload(
        self,
        tx: Sender<Report>,
        demos: Vec<Demonstration>,
        already: usize,
    ) -> Result<()> {
        let mut client = self.client().await?;
        if self.create_task {
            let spec = pb::TaskSpec {
                name: self.task.clone(),
                description: "taught in firl teach".into(),
                pool: builtin_pool(),
                observation: Some(pb::ObservationSelection {
                    kind: Some(pb::observation_selection::Kind::Minimal(true)),
                }),
                fit: None,
                auto_refit: false,
                rollout: None,
                learn_from_corrections: false,
            };
            match client
                .tasks
                .create_task(pb::CreateTaskRequest { spec: Some(spec) })
                .await
            {
                Ok(_) => {
                    let _ = tx.send(Report::Status(format!(
                        "Created task {} over the built-in pool.",
                        self.task
                    )));
                }
                Err(s) if s.code() == tonic::Code::AlreadyExists => {}
                Err(s) => {
                    return Err(anyhow::anyhow!(
                        "creating task {}: {}",
                        self.task,
                        s.message()
                    ));
                }
            }
        }
        for (count, demo) in (already + 1..).zip(&demos) {
            let d = client
                .upload_demo(&self.task, demo, 64)
                .await
                .map_err(|e| match e.downcast_ref::<tonic::Status>() {
                    Some(s) if s.code() == tonic::Code::NotFound => anyhow::anyhow!(
                        "uploading to task {}: {} (start firl teach with --create-task to create it)",
                        self.task,
                        s.message()
                    ),
                    _ => e.context(format!("uploading to task {}", self.task)),
                })?;
            let _ = tx.send(Report::Uploaded {
                count,
                message: format!(
                    "Uploaded demonstration {} ({} steps) to task {}.",
                    d.id, d.steps, self.task
                ),
            });
        }
        Ok(())
    }

    /// Starts a fit and reports every update until it ends.
    pub async fn fit(self, tx: Sender<Report>) -> Result<()> {
        let mut client = self.client().await?;
        let task = client
            .tasks
            .get_task(pb::GetTaskRequest {
                name: self.task.clone(),
            })
            .await
            .map_err(|s| anyhow::anyhow!("task {}: {}", self.task, s.message()))?
            .into_inner();
        let max_epochs = task
            .spec
            .and_then(|s| s.fit)
            .map_or(0, |f| f.max_epochs)
            .max(1);
        let job = client
            .fits
            .start_fit(pb::StartFitRequest {
                task: self.task.clone(),
                force: false,
            })
            .await
            .map_err(|s| anyhow::anyhow!("starting a fit of {}: {}", self.task, s.message()))?
            .into_inner();
        let view = |j: &pb::Job| FitView {
            job: j.id.clone(),
            state: pb::JobState::try_from(j.state).map_or("unknown".into(), |s| {
                s.as_str_name()
                    .trim_start_matches("JOB_STATE_")
                    .to_lowercase()
            }),
            epoch: j.epoch,
            max_epochs,
            loss: j.loss,
            controller_version: j.controller_version,
            finished: j.finished.is_some() || j.state >= pb::JobState::Succeeded as i32,
        };
        let _ = tx.send(Report::Fit(view(&job)));
        let mut stream = client
            .fits
            .watch_job(pb::GetJobRequest { id: job.id.clone() })
            .await
            .context("watching the fit")?
            .into_inner();
        while let Some(j) = stream.message().await.context("watching the fit")? {
            let _ = tx.send(Report::Fit(view(&j)));
            if j.state == pb::JobState::Failed as i32 {
                anyhow::bail!("fit job {} failed: {}", j.id, j.error);
            }
        }
        Ok(())
    }

    /// A correction: the episode of `spec` from `seed`, `actions` executed in it (the
    /// agent's first, then the person's from the takeover), sent through one ActStream as a
    /// person taking over sends it (each step's `executed_action` when it differs from the
    /// returned action, and its reward), then its end; the server keeps the steps from the
    /// takeover on as a correction demonstration when the episode succeeded.
    pub async fn correct(
        self,
        tx: Sender<Report>,
        spec: TaskSpec,
        seed: u64,
        actions: Vec<crate::env::Action>,
    ) -> Result<()> {
        use crate::env::memory::MemoryInputs;
        let mut client = self.client().await?;
        let (stream_tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
        let mut replies = client
            .acting
            .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .context("opening an ActStream for the correction")?
            .into_inner();
        let mut ep = spec.generate(seed);
        let grid_size = ep.world.size() as u32;
        let (mut executed, mut reward, mut total) = (None, None, 0.0f64);
        for (k, &action) in actions.iter().enumerate() {
            if ep.is_done() {
                break;
            }
            stream_tx
                .send(pb::ActStreamRequest {
                    task: if k == 0 {
                        self.task.clone()
                    } else {
                        String::new()
                    },
                    observation: Some(crate::client::observation_with(
                        &ep,
                        MemoryInputs::DoorsAndUnseen,
                    )),
                    episode_start: k == 0,
                    grid_size: if k == 0 { grid_size } else { 0 },
                    executed_action: executed,
                    reward,
                    ..Default::default()
                })
                .await
                .context("the ActStream session closed")?;
            let reply = replies
                .message()
                .await
                .context("sending the correction")?
                .context("the session ended early")?;
            executed = (action as u32 != reply.action).then_some(action as u32);
            let r = ep.step(action).reward;
            reward = Some(r);
            total += f64::from(r);
        }
        stream_tx
            .send(pb::ActStreamRequest {
                episode_end: Some(pb::EpisodeEnd {
                    success: ep.is_success(),
                    total_return: total,
                    steps: ep.steps() as u32,
                    executed_action: executed,
                    reward,
                    ..Default::default()
                }),
                ..Default::default()
            })
            .await
            .context("the ActStream session closed")?;
        let end = replies
            .message()
            .await
            .context("ending the correction's episode")?
            .context("the session ended early")?;
        let _ = tx.send(Report::Status(
            match (end.correction_demo_id, ep.is_success()) {
                (id, _) if id > 0 => format!(
                    "Your correction of episode {seed} is demonstration {id} of task {}.",
                    self.task
                ),
                (_, true) if !end.correction_refused.is_empty() => {
                    format!(
                        "The server refused the correction: {}",
                        end.correction_refused
                    )
                }
                (_, true) => "You did as the agent would have: no correction to keep.".into(),
                (_, false) => {
                    format!("Episode {seed} failed after your takeover: no correction kept.")
                }
            },
        ));
        Ok(())
    }

    /// The task's fitted agent plays a fresh episode of `spec` through ActStream.
    pub async fn replay(self, tx: Sender<Report>, spec: TaskSpec, seed: u64) -> Result<()> {
        let mut client = self.client().await?;
        let frames =
            crate::render::play::grid_agent(&mut client, &self.task, spec.generate(seed)).await?;
        let _ = tx.send(Report::Replay { seed, frames });
        Ok(())
    }
}
