//! A small firl.v1 client: what `firl quickstart`, the benchmarks and the tests use to drive a
//! server (any firl server, local or remote).

use crate::api::v1 as pb;
use crate::api::v1::{acting_client::ActingClient, demonstrations_client::DemonstrationsClient};
use crate::api::v1::{
    fits_client::FitsClient, skills_client::SkillsClient, tasks_client::TasksClient,
};
use crate::demo::Demonstration;
use crate::env::memory::MemoryInputs;
use crate::env::{Action, Episode, TaskSpec};
use anyhow::{Context, Result, bail};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

mod connect;
pub use connect::{Connect, Credentials, Transport, server_url};
pub mod upload;

#[derive(Clone)]
pub struct Client {
    pub skills: SkillsClient<Transport>,
    pub tasks: TasksClient<Transport>,
    pub demos: DemonstrationsClient<Transport>,
    pub fits: FitsClient<Transport>,
    pub acting: ActingClient<Transport>,
    /// What to send after the image when acting: the door memory, and the unseen-cell counts
    /// too, for tasks whose skills read them (a server ignores what its skills do not read);
    /// nothing by default. Uploaded demonstration steps carry what they were recorded with.
    pub memory: MemoryInputs,
}

impl Client {
    /// Connects without a token or TLS settings (`https://` trusts this build's roots).
    pub async fn connect(url: &str) -> Result<Client> {
        Client::connect_with(&Connect::new(url)).await
    }

    /// Connects with a token and TLS settings (see [`Connect`]).
    pub async fn connect_with(how: &Connect) -> Result<Client> {
        let credentials = how.credentials()?;
        Ok(Client::with_credentials(how.channel().await?, credentials))
    }

    /// A client on `channel` that sends no token.
    pub fn from_channel(channel: Channel) -> Client {
        Client::with_credentials(channel, Credentials::default())
    }

    pub fn with_credentials(channel: Channel, credentials: Credentials) -> Client {
        let max = 64 * 1024 * 1024;
        let t = |c: &Channel| InterceptedService::new(c.clone(), credentials.clone());
        Client {
            skills: SkillsClient::new(t(&channel)).max_decoding_message_size(max),
            tasks: TasksClient::new(t(&channel)),
            demos: DemonstrationsClient::new(t(&channel)),
            fits: FitsClient::new(t(&channel)),
            acting: ActingClient::new(t(&channel)),
            memory: MemoryInputs::None,
        }
    }

    /// Uploads one demonstration in chunks of `chunk` steps (with the door memory and
    /// unseen-cell counts its steps carry; the server keeps them for skills the task may use
    /// later).
    pub async fn upload_demo(
        &mut self,
        task: &str,
        demo: &Demonstration,
        chunk: usize,
    ) -> Result<pb::Demonstration> {
        let mut messages = vec![pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: task.into(),
                feature_names: crate::env::FEATURE_NAMES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
                description: format!("instructor demonstration, episode seed {}", demo.seed),
                ..Default::default()
            }),
            steps: Vec::new(),
        }];
        for c in demo.steps.chunks(chunk.max(1)) {
            messages.push(pb::UploadDemonstrationRequest {
                header: None,
                steps: c.iter().map(crate::api::wire::demo_step).collect(),
            });
        }
        Ok(self
            .demos
            .upload_demonstration(tokio_stream::iter(messages))
            .await?
            .into_inner())
    }

    /// Starts a fit and follows it to its end; returns the final job.
    pub async fn fit(&mut self, task: &str) -> Result<pb::Job> {
        let job = self
            .fits
            .start_fit(pb::StartFitRequest {
                task: task.into(),
                force: false,
            })
            .await?
            .into_inner();
        self.wait(&job.id).await
    }

    pub async fn wait(&mut self, id: &str) -> Result<pb::Job> {
        let mut stream = self
            .fits
            .watch_job(pb::GetJobRequest { id: id.into() })
            .await?
            .into_inner();
        let mut last = None;
        while let Some(j) = stream.message().await? {
            last = Some(j);
        }
        last.context("the watch stream ended without a job")
    }

    /// Plays `episodes` seeded episodes of `spec` through one `ActStream` session, reporting
    /// how each ended (`episode_end`); returns the number of successes and the controller
    /// versions used.
    pub async fn play(
        &mut self,
        task: &str,
        spec: &TaskSpec,
        episodes: usize,
        seed: u64,
    ) -> Result<(usize, Vec<u32>)> {
        let (tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
        let mut replies = self
            .acting
            .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await?
            .into_inner();
        let (mut successes, mut versions) = (0, Vec::new());
        for k in 0..episodes as u64 {
            let mut ep: Episode = spec.generate(seed + k);
            let mut first = true;
            let mut total_return = 0.0f64;
            while !ep.is_done() {
                tx.send(pb::ActStreamRequest {
                    task: if first { task.into() } else { String::new() },
                    observation: Some(observation_with(&ep, self.memory)),
                    episode_start: first,
                    ..Default::default()
                })
                .await
                .context("the session closed")?;
                let reply = replies
                    .message()
                    .await?
                    .context("the session ended early")?;
                if first {
                    versions.push(reply.controller_version);
                }
                first = false;
                let Some(action) = Action::from_index(reply.action as usize) else {
                    bail!(
                        "server returned action {} outside MiniGrid's seven",
                        reply.action
                    );
                };
                total_return += f64::from(ep.step(action).reward);
            }
            successes += ep.is_success() as usize;
            // The outcome is counted for the version that acted (docs/service.md "Outcomes
            // and rollout"); the id makes the episode's report unique.
            tx.send(pb::ActStreamRequest {
                episode_end: Some(pb::EpisodeEnd {
                    episode_id: String::new(),
                    success: ep.is_success(),
                    total_return,
                    steps: ep.steps() as u32,
                    ..Default::default()
                }),
                ..Default::default()
            })
            .await
            .context("the session closed")?;
            replies
                .message()
                .await?
                .context("the session ended before the episode's end was counted")?;
        }
        Ok((successes, versions))
    }
}

/// The wire form of an episode's current observation.
pub fn observation(ep: &Episode) -> pb::Observation {
    pb::Observation {
        observation: ep.observe().iter().map(|&v| f32::from(v)).collect(),
        minimal: ep.minimal_obs(),
        features: ep.features(),
    }
}

/// [`observation`] with the episode's raw door memory after the image (171 values), for
/// tasks whose skills read it.
pub fn observation_with_memory(ep: &Episode) -> pb::Observation {
    observation_with(ep, MemoryInputs::Doors)
}

/// [`observation`] followed by the raw values of `memory` (147, 171 or 175 values in all).
pub fn observation_with(ep: &Episode, memory: MemoryInputs) -> pb::Observation {
    let mut o = observation(ep);
    o.observation
        .extend(memory.raw(ep).iter().map(|&v| v as f32));
    o
}

/// The built-in pool as task skill refs following the latest versions.
pub fn builtin_pool() -> Vec<pb::SkillRef> {
    crate::env::Color::ALL
        .iter()
        .map(|c| pb::SkillRef {
            name: crate::learn::skills::skill_name(*c),
            version: 0,
        })
        .collect()
}

/// A task named `name` over the built-in pool, choosing from the minimal observation, with
/// the default fit settings and rollout.
pub fn builtin_task(name: &str, description: &str, auto_refit: bool) -> pb::TaskSpec {
    pb::TaskSpec {
        name: name.into(),
        description: description.into(),
        pool: builtin_pool(),
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit: None,
        auto_refit,
        rollout: None,
        learn_from_corrections: false,
    }
}

/// `firl quickstart`: demo → task → fit → episodes, against a running server.
pub async fn quickstart(
    server: &Connect,
    task_name: &str,
    order: Vec<crate::env::Color>,
    episodes: usize,
    seed: u64,
) -> Result<f64> {
    let mut client = Client::connect_with(server).await?;
    let spec = TaskSpec::open_doors(order);
    spec.validate().map_err(anyhow::Error::msg)?;
    let demo = crate::demo::record_with_instructor(&spec, 1, seed)
        .demonstrations
        .remove(0);
    println!(
        "recorded an instructor demonstration: {} steps, return {}",
        demo.steps.len(),
        demo.total_reward
    );
    let description = format!("open the doors in the order {:?}", spec.order());
    let spec_msg = builtin_task(task_name, &description, true);
    match client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(spec_msg),
        })
        .await
    {
        Ok(_) => println!("created task {task_name:?} over the six built-in skills"),
        Err(s) if s.code() == tonic::Code::AlreadyExists => {
            // Adding this order's demonstration to a task of another order (or someone
            // else's task) would mix two tasks in one controller.
            let existing = client
                .tasks
                .get_task(pb::GetTaskRequest {
                    name: task_name.into(),
                })
                .await
                .context("reading the existing task")?
                .into_inner();
            let theirs = existing.spec.map(|s| s.description).unwrap_or_default();
            if theirs != description {
                bail!(
                    "task {task_name:?} exists on the server as {theirs:?}, not {description:?}; \
                     pass another --task-name (or leave it out: it follows --order)"
                );
            }
            println!("task {task_name:?} exists; adding to it")
        }
        Err(s) => return Err(s).context("creating the task"),
    }
    let d = client.upload_demo(task_name, &demo, 8).await?;
    println!("uploaded demonstration {} ({} steps)", d.id, d.steps);
    let job = client.fit(task_name).await?;
    if job.state != pb::JobState::Succeeded as i32 {
        bail!(
            "fit job {} ended in state {} ({})",
            job.id,
            job.state,
            job.error
        );
    }
    println!(
        "fit job {} succeeded: controller version {}, loss {:.2e}",
        job.id, job.controller_version, job.loss
    );
    let (ok, _) = client
        .play(
            task_name,
            &spec,
            episodes,
            crate::reproduce::held_out_seed(seed),
        )
        .await?;
    let rate = ok as f64 / episodes.max(1) as f64;
    println!(
        "success: {ok}/{episodes} held-out episodes ({:.1}%)",
        100.0 * rate
    );
    Ok(rate)
}
