//! `firl bench cluster`: replicas sharing one library through etcd, on loopback. It starts
//! an etcd cluster and `firl serve` replicas as child processes, teaches a task on the first
//! replica, then measures and checks, printing each figure:
//! - propagation: a refit ends on replica A; how long until the last replica's next Act
//!   uses the new controller (p50, p99);
//! - a replica killed with SIGKILL mid-fit: the job ends once, on another replica;
//! - one etcd member killed and restarted, then the whole etcd killed and restarted
//!   (`cycles` times) while clients write: writes are refused UNAVAILABLE while etcd is
//!   down, acting from cached controllers goes on, and every acknowledged write is there
//!   afterwards;
//! - Act throughput with 1, 2, … replicas side by side.

use super::local_cluster::{EtcdMember, Replica, etcd_cluster, store_url};
use crate::api::v1 as pb;
use crate::client::{Client, builtin_task, observation};
use crate::env::{Color, TaskSpec};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What `firl bench cluster` runs.
#[derive(Clone, Debug)]
pub struct ClusterBench {
    pub replicas: usize,
    pub members: usize,
    /// Refits whose propagation is timed.
    pub updates: usize,
    /// Whole-etcd kill/restart cycles under writes.
    pub cycles: usize,
    /// Seconds per throughput measurement.
    pub seconds: f64,
    /// The etcd binary (`None`: `FIRL_ETCD`, else `etcd` on PATH).
    pub etcd: Option<PathBuf>,
}

const TASK: &str = "doors";

fn spec() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue])
}

fn act(seed: u64) -> pb::ActRequest {
    pb::ActRequest {
        task: TASK.into(),
        observation: Some(observation(&spec().generate(seed))),
        ..Default::default()
    }
}

/// The p-th percentile (0..=100) of `xs` (sorted here), nearest rank.
fn percentile(xs: &mut [f64], p: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * xs.len() as f64).ceil() as usize;
    xs[rank.clamp(1, xs.len()) - 1]
}

pub fn cluster_bench(options: &ClusterBench) -> Result<()> {
    if options.replicas < 2 || options.members < 1 {
        bail!("--replicas must be at least 2 (one is killed) and --members at least 1");
    }
    let etcd = match &options.etcd {
        Some(p) => p.clone(),
        None => super::local_cluster::etcd_binary()?,
    };
    let firl = std::env::current_exe().context("finding the firl binary")?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(run(options, &etcd, &firl))
}

/// The started cluster: its processes and a client of each replica.
struct Cluster {
    members: Vec<EtcdMember>,
    replicas: Vec<Replica>,
    clients: Vec<Client>,
    dirs: Vec<tempfile::TempDir>,
    url: String,
    firl: PathBuf,
}

impl Cluster {
    async fn connect(addr: &str) -> Result<Client> {
        Client::connect(&format!("http://{addr}")).await
    }

    /// Starts replica `i` again on its data directory (after a kill).
    async fn restart_replica(&mut self, i: usize) -> Result<()> {
        let (firl, dir, url) = (
            self.firl.clone(),
            self.dirs[i].path().to_path_buf(),
            self.url.clone(),
        );
        let replica = tokio::task::spawn_blocking(move || {
            Replica::start(&firl, &dir, &["--store", &url, "--no-seed"])
        })
        .await??;
        self.clients[i] = Self::connect(&replica.addr).await?;
        self.replicas[i] = replica;
        Ok(())
    }
}

async fn start(options: &ClusterBench, etcd: &Path, firl: &Path) -> Result<Cluster> {
    let (etcd, n) = (etcd.to_path_buf(), options.members);
    let members = tokio::task::spawn_blocking(move || etcd_cluster(&etcd, n, &[])).await??;
    let url = store_url(&members, "bench");
    let mut dirs = Vec::new();
    let mut replicas = Vec::new();
    let mut clients = Vec::new();
    for _ in 0..options.replicas {
        let dir = tempfile::tempdir()?;
        let (firl, path, url) = (firl.to_path_buf(), dir.path().to_path_buf(), url.clone());
        let replica =
            tokio::task::spawn_blocking(move || Replica::start(&firl, &path, &["--store", &url]))
                .await??;
        clients.push(Cluster::connect(&replica.addr).await?);
        replicas.push(replica);
        dirs.push(dir);
    }
    Ok(Cluster {
        members,
        replicas,
        clients,
        dirs,
        url,
        firl: firl.to_path_buf(),
    })
}

/// Creates the task over the built-in pool on replica 0, uploads one demonstration, fits.
async fn teach(client: &mut Client) -> Result<()> {
    let spec_msg = builtin_task(TASK, "open the red door, then the blue one", false);
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(spec_msg),
        })
        .await?;
    let demo = crate::demo::record_with_instructor(&spec(), 1, 77)
        .demonstrations
        .remove(0);
    client.upload_demo(TASK, &demo, 16).await?;
    let job = client.fit(TASK).await?;
    if job.state != pb::JobState::Succeeded as i32 {
        bail!("the first fit ended {job:?}");
    }
    Ok(())
}

/// Starts a forced refit on `client`'s replica; returns its job.
async fn refit(client: &mut Client) -> Result<pb::Job> {
    Ok(client
        .fits
        .start_fit(pb::StartFitRequest {
            task: TASK.into(),
            force: true,
        })
        .await?
        .into_inner())
}

// Over 100 lines: the phases run one after the other on one cluster, each printing its
// figures, and their order is the point (every later phase checks what earlier ones wrote).
async fn run(options: &ClusterBench, etcd: &Path, firl: &Path) -> Result<()> {
    println!(
        "firl bench cluster: {} replicas, {} etcd members, on loopback",
        options.replicas, options.members
    );
    let mut cluster = start(options, etcd, firl).await?;
    let last = options.replicas - 1;
    teach(&mut cluster.clients[0]).await?;

    // Propagation: a refit ends on A; the last replica's next Act uses it.
    let mut delays = Vec::new();
    for _ in 0..options.updates {
        let job = refit(&mut cluster.clients[0]).await?;
        let done = cluster.clients[0].wait(&job.id).await?;
        let ended = Instant::now();
        loop {
            let r = cluster.clients[last].acting.act(act(1)).await?.into_inner();
            if r.controller_version == done.controller_version {
                break;
            }
            if ended.elapsed() > Duration::from_secs(30) {
                bail!(
                    "replica {last} never acted with controller {}",
                    done.controller_version
                );
            }
        }
        delays.push(ended.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "propagation, a new controller on replica 0 → replica {last}'s next Act: p50 {:.1} ms, p99 {:.1} ms over {} refits",
        percentile(&mut delays, 50.0),
        percentile(&mut delays, 99.0),
        delays.len()
    );

    fit_survives_a_replica_kill(&mut cluster).await?;
    writes_survive_etcd_restarts(&mut cluster, options.cycles).await?;
    throughput(&mut cluster, options.seconds).await?;
    if std::env::var_os("FIRL_BENCH_KEEP_LOGS").is_some() {
        for (i, d) in cluster.dirs.iter_mut().enumerate() {
            d.disable_cleanup(true);
            println!(
                "replica {i}'s log: {}",
                d.path().join("serve.log").display()
            );
        }
    }
    Ok(())
}

/// Replica 0 is killed with SIGKILL while it runs a fit; another ends the job, once.
async fn fit_survives_a_replica_kill(cluster: &mut Cluster) -> Result<()> {
    let jobs_before = list_jobs(&mut cluster.clients[1]).await?.len();
    let job = refit(&mut cluster.clients[0]).await?;
    let mut watch = cluster.clients[0]
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await?
        .into_inner();
    let mut state = job.state;
    while state != pb::JobState::Running as i32 {
        state = watch
            .message()
            .await?
            .context("the job's watch ended before it ran")?
            .state;
    }
    cluster.replicas[0].kill();
    let killed = Instant::now();
    let done = cluster.clients[1].wait(&job.id).await?;
    let jobs = list_jobs(&mut cluster.clients[1]).await?;
    let ended_once = jobs.len() == jobs_before + 1
        && jobs.iter().filter(|j| j.id == job.id).count() == 1
        && done.state == pb::JobState::Succeeded as i32;
    println!(
        "replica 0 killed mid-fit: job {} ended {} on another replica {:.1} s later; ended once: {ended_once}",
        job.id,
        state_name(done.state),
        killed.elapsed().as_secs_f64()
    );
    if !ended_once {
        bail!("the killed replica's fit did not end exactly once: {done:?}");
    }
    cluster.restart_replica(0).await
}

fn state_name(state: i32) -> &'static str {
    pb::JobState::try_from(state).map_or("UNKNOWN", |s| s.as_str_name())
}

async fn list_jobs(client: &mut Client) -> Result<Vec<pb::Job>> {
    Ok(client
        .fits
        .list_jobs(pb::ListJobsRequest { task: TASK.into() })
        .await?
        .into_inner()
        .jobs)
}

/// Creates task `name` on `client`'s replica: `Ok(true)` acknowledged, `Ok(false)` refused
/// UNAVAILABLE (etcd down), anything else an error.
async fn write(client: &mut Client, name: &str) -> Result<bool> {
    let spec = builtin_task(name, "", false);
    match client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
    {
        Ok(_) => Ok(true),
        Err(s) if s.code() == tonic::Code::Unavailable => Ok(false),
        Err(s) => Err(s).with_context(|| format!("creating {name}")),
    }
}

/// One member killed and restarted, then the whole etcd, `cycles` times, while replicas
/// take writes round-robin; every acknowledged write must be there at the end.
async fn writes_survive_etcd_restarts(cluster: &mut Cluster, cycles: usize) -> Result<()> {
    let mut acked = Vec::new();
    let (mut refused, mut acts_down, mut next) = (0usize, 0usize, 0usize);
    let replicas = cluster.clients.len();
    let mut burst =
        async |cluster: &mut Cluster, n: usize, acked: &mut Vec<String>| -> Result<usize> {
            let mut refused = 0;
            for _ in 0..n {
                let name = format!("w{next}");
                next += 1;
                if write(&mut cluster.clients[next % replicas], &name).await? {
                    acked.push(name);
                } else {
                    refused += 1;
                }
            }
            Ok(refused)
        };
    // One member of several down: once the others have a leader (an election takes about
    // a second when the leader was the one killed), a quorum remains and writes go on.
    let members = cluster.members.len();
    let refused_minority = if members >= 3 {
        cluster.members[0].kill();
        tokio::time::sleep(Duration::from_millis(2500)).await;
        let refused = burst(cluster, 20, &mut acked).await?;
        cluster.members[0].restart()?;
        format!("{refused} writes refused of 20")
    } else {
        "not tried (a quorum to keep needs 3 members)".to_string()
    };
    for _ in 0..cycles {
        burst(cluster, 10, &mut acked).await?;
        for m in &mut cluster.members {
            m.kill();
        }
        // Replicas notice within a second; writes are refused, acting goes on from memory.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        // Each refused write waits for etcd about 2 s before UNAVAILABLE.
        refused += burst(cluster, 2, &mut acked).await?;
        for c in &mut cluster.clients {
            if c.acting.act(act(3)).await.is_ok() {
                acts_down += 1;
            }
        }
        for m in &mut cluster.members {
            m.restart()?;
        }
        wait_writable(cluster).await?;
    }
    burst(cluster, 10, &mut acked).await?;
    let stored: std::collections::BTreeSet<String> = cluster.clients[0]
        .tasks
        .list_tasks(pb::ListTasksRequest::default())
        .await?
        .into_inner()
        .tasks
        .into_iter()
        .filter_map(|t| t.spec.map(|s| s.name))
        .collect();
    let lost: Vec<&String> = acked.iter().filter(|n| !stored.contains(*n)).collect();
    println!(
        "etcd restarts: 1 of {members} members down (2.5 s after): {refused_minority}; whole etcd down {cycles} times: {refused} of {} writes refused UNAVAILABLE, {acts_down} of {} Acts answered from cache; {} acknowledged writes, {} lost",
        cycles * 2,
        cycles * replicas,
        acked.len(),
        lost.len()
    );
    if !lost.is_empty() {
        bail!("acknowledged writes lost across etcd restarts: {lost:?}");
    }
    Ok(())
}

/// Waits until every replica takes writes again after etcd came back.
async fn wait_writable(cluster: &mut Cluster) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(60);
    for (i, c) in cluster.clients.iter_mut().enumerate() {
        loop {
            match c
                .tasks
                .get_task(pb::GetTaskRequest { name: TASK.into() })
                .await
            {
                Ok(_) => break,
                Err(s) if s.code() == tonic::Code::Unavailable && Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(s) => {
                    return Err(s).with_context(|| format!("replica {i} after etcd restarted"));
                }
            }
        }
    }
    Ok(())
}

/// Act throughput with the first 1, 2, … replicas, 8 clients per replica, side by side.
async fn throughput(cluster: &mut Cluster, seconds: f64) -> Result<()> {
    let mut row = Vec::new();
    for n in 1..=cluster.replicas.len() {
        let mut tasks = Vec::new();
        let until = Instant::now() + Duration::from_secs_f64(seconds);
        for r in 0..n {
            for k in 0..8u64 {
                let addr = cluster.replicas[r].addr.clone();
                tasks.push(tokio::spawn(async move {
                    let mut client = Cluster::connect(&addr).await?;
                    let mut done = 0u64;
                    while Instant::now() < until {
                        client.acting.act(act(k)).await?;
                        done += 1;
                    }
                    Ok::<u64, anyhow::Error>(done)
                }));
            }
        }
        let mut total = 0;
        for t in tasks {
            total += t.await??;
        }
        row.push(format!("{n}: {:.0}/s", total as f64 / seconds));
    }
    println!(
        "Act throughput by replicas (8 clients each, {} CPU cores shared by all): {}",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        row.join(", ")
    );
    Ok(())
}
