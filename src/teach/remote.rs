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

    /// The task's fitted agent plays a fresh episode of `spec` through ActStream.
    pub async fn replay(self, tx: Sender<Report>, spec: TaskSpec, seed: u64) -> Result<()> {
        let mut client = self.client().await?;
        let frames =
            crate::render::play::grid_agent(&mut client, &self.task, spec.generate(seed)).await?;
        let _ = tx.send(Report::Replay { seed, frames });
        Ok(())
    }
}
