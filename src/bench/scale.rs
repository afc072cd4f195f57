//! `firl bench scale`: how costs grow with the work, against a `firl serve` child process
//! on loopback (its own memory, its own startup): Act and fit against pool size, listing,
//! reading and startup against library size, memory and Act latency against open sessions,
//! and upload → controller against the demonstrations a task holds.

use super::local_cluster::Replica;
use super::{act_latencies, percentile};
use crate::api::v1 as pb;
use crate::client::Client;
use crate::env::{Color, TaskSpec};
use crate::policy::{LayerWeights, SkillPackage};
use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use std::path::Path;
use std::time::Instant;

/// The sizes of each table's rows.
#[derive(Clone, Debug)]
pub struct ScaleBench {
    pub pools: Vec<usize>,
    pub versions: Vec<usize>,
    pub tasks: usize,
    pub sessions: Vec<usize>,
    pub demos: Vec<usize>,
    /// Requests per latency figure.
    pub requests: usize,
}

impl ScaleBench {
    /// The sizes.
    pub fn full() -> ScaleBench {
        ScaleBench {
            pools: vec![6, 60, 600, 1_024],
            versions: vec![100, 1_000, 10_000],
            tasks: 1_000,
            sessions: vec![10, 100, 1_000],
            demos: vec![1, 10, 100],
            requests: 1_000,
        }
    }

    /// Each table's two smallest rows, for a smoke test.
    pub fn quick() -> ScaleBench {
        ScaleBench {
            pools: vec![6, 60],
            versions: vec![100, 300],
            tasks: 30,
            sessions: vec![10, 100],
            demos: vec![1, 10],
            requests: 100,
        }
    }
}

/// Versions per skill name in the library-size table.
const VERSIONS_PER_SKILL: usize = 10;
/// Uploads in flight while the bench fills the library.
const UPLOADERS: usize = 8;
/// ActStream sessions per connection (HTTP/2 streams of one client channel).
const SESSIONS_PER_CONNECTION: usize = 100;

pub fn scale_bench(bench: &ScaleBench) -> Result<()> {
    if bench.requests == 0 || bench.tasks == 0 || bench.sessions.contains(&0) {
        bail!("bench scale: requests, tasks and every session count must be at least 1");
    }
    let binary = std::env::current_exe().context("finding the firl binary")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    println!(
        "a `firl serve` child process on loopback (its default sled store) and this process as \
         its clients, sharing {} cores",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    rt.block_on(async {
        pool_table(&binary, bench).await?;
        library_table(&binary, bench).await?;
        session_table(&binary, bench).await?;
        demo_table(&binary, bench).await
    })
}

/// Resident memory of process `pid` in MiB (Linux: VmRSS of /proc/PID/status).
fn rss_mib(pid: u32) -> Result<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .context("no VmRSS in /proc/PID/status")?;
    Ok(kb / 1024.0)
}

/// Milliseconds since `t`.
fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// p50 and p99 of `lat`, sorted in place (NaN when empty).
fn p50_p99(lat: &mut [f64]) -> (f64, f64) {
    if lat.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    lat.sort_by(f64::total_cmp);
    (percentile(lat, 0.5), percentile(lat, 0.99))
}

async fn server(binary: &Path, dir: &Path) -> Result<(Replica, Client)> {
    let replica = Replica::start(binary, dir, &[])?;
    let client = Client::connect(&replica.addr).await?;
    Ok((replica, client))
}

/// The seeded pool's six packages (what `firl serve` stores at first start).
fn seed_packages() -> Result<Vec<SkillPackage>> {
    crate::policy::builtin::BuiltinPool::default().packages()
}

/// The seeded skills' names: the built-in pool's, which `firl serve` seeds.
fn seed_names() -> Vec<String> {
    crate::client::builtin_pool()
        .into_iter()
        .map(|r| r.name)
        .collect()
}

/// `PutSkill` of `package` under `name`, its weights as stored.
async fn put(client: &mut Client, package: &SkillPackage, name: String) -> Result<()> {
    let weights = crate::policy::skill::weights_to_safetensors(&package.weights);
    let mut manifest = crate::client::upload::package_manifest(package, &weights);
    manifest.name = name.clone();
    let mut messages = vec![pb::PutSkillRequest {
        manifest: Some(manifest),
        weights_chunk: Vec::new(),
    }];
    for c in weights.chunks(crate::client::upload::WEIGHTS_CHUNK_BYTES) {
        messages.push(pb::PutSkillRequest {
            manifest: None,
            weights_chunk: c.to_vec(),
        });
    }
    client
        .skills
        .put_skill(tokio_stream::iter(messages))
        .await
        .with_context(|| format!("PutSkill {name}"))?;
    Ok(())
}

/// Runs `uploads` (name, package) through [`UPLOADERS`] concurrent clients.
async fn put_all(client: &Client, uploads: Vec<(String, SkillPackage)>) -> Result<()> {
    let queue = std::sync::Arc::new(std::sync::Mutex::new(uploads));
    let mut workers = Vec::new();
    for _ in 0..UPLOADERS {
        let (mut c, queue) = (client.clone(), queue.clone());
        workers.push(tokio::spawn(async move {
            loop {
                let next = queue.lock().expect("lock").pop();
                let Some((name, package)) = next else {
                    return Ok::<(), anyhow::Error>(());
                };
                put(&mut c, &package, name).await?;
            }
        }));
    }
    for w in workers {
        w.await??;
    }
    Ok(())
}

/// A task over `pool` (skill names, following their latest versions) choosing from the
/// minimal observation.
async fn create_task(client: &mut Client, name: &str, pool: &[String]) -> Result<()> {
    let mut spec = crate::client::builtin_task(name, "firl bench scale", false);
    spec.pool = pool
        .iter()
        .map(|n| pb::SkillRef {
            name: n.clone(),
            version: 0,
        })
        .collect();
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .with_context(|| format!("CreateTask {name}"))?;
    Ok(())
}

/// A fit of `task` followed to its end: its ms and the epochs its early stopping took (the
/// fit proper's, not the held-out fits'); an error unless it succeeded.
async fn fit(client: &mut Client, task: &str) -> Result<(f64, u32)> {
    let t = Instant::now();
    let job = client.fit(task).await?;
    if job.state != pb::JobState::Succeeded as i32 {
        bail!("the fit of {task} ended {:?}: {}", job.state(), job.error);
    }
    Ok((ms(t), job.epoch))
}

fn door_task() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow])
}

/// An Act request on `task` for the first step of a seeded episode, with the memory values
/// the seeded pool reads.
fn act_request(task: &str) -> Result<pb::ActRequest> {
    let memory = seed_packages()?[0].meta.observation.memory();
    Ok(pb::ActRequest {
        task: task.into(),
        observation: Some(crate::client::observation_with(
            &door_task().generate(1),
            memory,
        )),
        ..Default::default()
    })
}

/// Act and fit against the task's pool size; the pools are the six seeded skills and copies
/// of them under other names, so every skill is a real network of the seeded size. The first
/// fit loads the skills no earlier row loaded; the refit finds them all loaded.
async fn pool_table(binary: &Path, bench: &ScaleBench) -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (replica, mut client) = server(binary, dir.path()).await?;
    let seeds = seed_packages()?;
    let demo = crate::demo::record_with_instructor(&door_task(), 1, 42)
        .demonstrations
        .remove(0);
    println!(
        "\n== pool size (a task over k skills, one demonstration of {} steps) ==",
        demo.steps.len()
    );
    println!(
        "{:>6} {:>10} {:>10} {:>7} {:>12} {:>12} {:>14}",
        "skills", "fit ms", "refit ms", "epochs", "Act p50 µs", "Act p99 µs", "server MiB"
    );
    let mut names: Vec<String> = seeds.iter().map(|p| p.meta.name.clone()).collect();
    for &k in &bench.pools {
        let uploads: Vec<_> = (names.len()..k)
            .map(|i| {
                let package = &seeds[i % seeds.len()];
                (
                    format!("{}-copy-{i:04}", package.meta.name),
                    package.clone(),
                )
            })
            .collect();
        names.extend(uploads.iter().map(|(n, _)| n.clone()));
        put_all(&client, uploads).await?;
        let task = format!("pool-{k}");
        create_task(&mut client, &task, &names[..k]).await?;
        client.upload_demo(&task, &demo, 64).await?;
        let (fit_ms, _) = fit(&mut client, &task).await?;
        let (refit_ms, epochs) = fit(&mut client, &task).await?;
        let request = act_request(&task)?;
        act_latencies(&mut client, &request, 10).await?;
        let (p50, p99) = p50_p99(&mut act_latencies(&mut client, &request, bench.requests).await?);
        println!(
            "{k:>6} {fit_ms:>10.0} {refit_ms:>10.0} {epochs:>7} {p50:>12.1} {p99:>12.1} {:>14.1}",
            rss_mib(replica.pid())?
        );
    }
    Ok(())
}

/// A small network (the seeded skills' observation and actions, one hidden layer of 16)
/// whose weights `seed` draws: distinct versions without the library's bytes dominating.
fn small_package(template: &SkillPackage, seed: u64) -> SkillPackage {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let sizes = vec![
        template.network.sizes[0],
        16,
        *template.network.sizes.last().expect("sizes"),
    ];
    let weights = sizes
        .windows(2)
        .map(|w| LayerWeights {
            inputs: w[0],
            outputs: w[1],
            weight: (0..w[0] * w[1])
                .map(|_| rng.random_range(-0.1..0.1))
                .collect(),
            bias: vec![0.0; w[1]],
        })
        .collect();
    SkillPackage {
        meta: template.meta.clone(),
        network: crate::policy::MlpConfig {
            sizes,
            activation: template.network.activation,
        },
        weights,
    }
}

/// ListSkills (every page), GetTask, startup and memory against the number of skill
/// versions stored, with `bench.tasks` tasks beside them.
async fn library_table(binary: &Path, bench: &ScaleBench) -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (mut replica, mut client) = server(binary, dir.path()).await?;
    let seeds = seed_packages()?;
    let seed_names = seed_names();
    let tasks: Vec<String> = (0..bench.tasks).map(|i| format!("task-{i:05}")).collect();
    for chunk in tasks.chunks(UPLOADERS) {
        let mut calls = Vec::new();
        for t in chunk {
            let (mut c, t, pool) = (client.clone(), t.clone(), seed_names.clone());
            calls.push(tokio::spawn(
                async move { create_task(&mut c, &t, &pool).await },
            ));
        }
        for c in calls {
            c.await??;
        }
    }
    println!(
        "\n== library size ({VERSIONS_PER_SKILL} versions a skill, networks {}→16→{}; {} tasks) ==",
        seeds[0].network.sizes[0],
        seeds[0].network.sizes.last().expect("sizes"),
        bench.tasks
    );
    println!(
        "{:>9} {:>16} {:>14} {:>12} {:>12} {:>14}",
        "versions", "ListSkills ms", "GetTask µs", "startup ms", "server MiB", "after start"
    );
    let mut stored = 0usize;
    for &versions in &bench.versions {
        let uploads: Vec<_> = (stored..versions)
            .map(|i| {
                let name = format!("lib-{:05}", i / VERSIONS_PER_SKILL);
                (name, small_package(&seeds[0], i as u64))
            })
            .collect();
        // Oldest first in the queue's pop order would reorder versions of one name across
        // uploaders; versions only need to differ, not to come in order.
        put_all(&client, uploads).await?;
        stored = versions;
        let mut list = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let listed = list_all(&mut client).await?;
            list.push(ms(t));
            let stored = versions / VERSIONS_PER_SKILL + seeds.len();
            if listed != stored {
                bail!("ListSkills gave {listed} skills, not the {stored} stored");
            }
        }
        let mut get = Vec::new();
        for i in 0..bench.requests {
            let t = Instant::now();
            client
                .tasks
                .get_task(pb::GetTaskRequest {
                    name: tasks[i % tasks.len()].clone(),
                })
                .await?;
            get.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let rss = rss_mib(replica.pid())?;
        replica.terminate()?;
        let t = Instant::now();
        replica = Replica::start(binary, dir.path(), &[])?;
        let startup = ms(t);
        client = Client::connect(&replica.addr).await?;
        let rss_after = rss_mib(replica.pid())?;
        println!(
            "{versions:>9} {:>16.1} {:>14.1} {startup:>12.0} {rss:>12.1} {rss_after:>14.1}",
            p50_p99(&mut list).0,
            p50_p99(&mut get).0,
        );
    }
    Ok(())
}

/// Every page of ListSkills (1,000 a page); the skills listed.
async fn list_all(client: &mut Client) -> Result<usize> {
    let (mut token, mut n) = (String::new(), 0);
    loop {
        let page = client
            .skills
            .list_skills(pb::ListSkillsRequest {
                page_size: 1000,
                page_token: token,
                ..Default::default()
            })
            .await?
            .into_inner();
        n += page.skills.len();
        if page.next_page_token.is_empty() {
            return Ok(n);
        }
        token = page.next_page_token;
    }
}

/// Memory per open ActStream session and step latency with every session stepping at once.
async fn session_table(binary: &Path, bench: &ScaleBench) -> Result<()> {
    let observation = act_request("sessions")?.observation;
    let step = move |k: usize| pb::ActStreamRequest {
        task: "sessions".into(),
        observation: observation.clone(),
        episode_start: k == 0,
        ..Default::default()
    };
    let steps = 20usize;
    println!(
        "\n== open sessions (ActStream, {SESSIONS_PER_CONNECTION} a connection, each stepping {steps} times at once) =="
    );
    println!(
        "{:>8} {:>18} {:>12} {:>12} {:>10}",
        "sessions", "KiB per session", "step p50 µs", "step p99 µs", "steps/s"
    );
    for &n in &bench.sessions {
        // A fresh server a row, its controller loaded by one Act first: memory earlier rows
        // freed is not there to reuse, and the difference is the sessions' (with their share
        // of their connection).
        let dir = tempfile::tempdir()?;
        let (replica, mut client) = server(binary, dir.path()).await?;
        fitted_task(&mut client, "sessions").await?;
        client.acting.act(act_request("sessions")?).await?;
        let before = rss_mib(replica.pid())?;
        let mut connections = Vec::new();
        for _ in 0..n.div_ceil(SESSIONS_PER_CONNECTION) {
            connections.push(Client::connect(&replica.addr).await?);
        }
        let mut sessions = Vec::new();
        for i in 0..n {
            let mut c = connections[i / SESSIONS_PER_CONNECTION].clone();
            let (tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
            let replies = c
                .acting
                .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await?
                .into_inner();
            sessions.push((tx, replies));
        }
        // One step each opens every session on the server.
        for (tx, replies) in &mut sessions {
            tx.send(step(0)).await?;
            replies.message().await?;
        }
        let open = rss_mib(replica.pid())?;
        let began = Instant::now();
        let start = std::sync::Arc::new(tokio::sync::Barrier::new(n));
        let mut stepping = Vec::new();
        for (tx, mut replies) in sessions {
            let (start, step) = (start.clone(), step.clone());
            stepping.push(tokio::spawn(async move {
                start.wait().await;
                let mut lat = Vec::with_capacity(steps);
                for k in 1..=steps {
                    let t = Instant::now();
                    tx.send(step(k)).await?;
                    replies.message().await?.context("the session ended")?;
                    lat.push(t.elapsed().as_secs_f64() * 1e6);
                }
                Ok::<Vec<f64>, anyhow::Error>(lat)
            }));
        }
        let mut lat = Vec::new();
        for s in stepping {
            lat.extend(s.await??);
        }
        let rate = lat.len() as f64 / began.elapsed().as_secs_f64();
        let (p50, p99) = p50_p99(&mut lat);
        println!(
            "{n:>8} {:>18.1} {p50:>12.1} {p99:>12.1} {rate:>10.0}",
            (open - before) * 1024.0 / n as f64
        );
    }
    Ok(())
}

/// A task named `task` over the seeded pool, fitted from one instructor demonstration.
async fn fitted_task(client: &mut Client, task: &str) -> Result<()> {
    let seeds = seed_names();
    create_task(client, task, &seeds).await?;
    let demo = crate::demo::record_with_instructor(&door_task(), 1, 42)
        .demonstrations
        .remove(0);
    client.upload_demo(task, &demo, 64).await?;
    fit(client, task).await?;
    Ok(())
}

/// Upload of a task's demonstrations and the fit over all of them.
async fn demo_table(binary: &Path, bench: &ScaleBench) -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (_replica, mut client) = server(binary, dir.path()).await?;
    let seeds = seed_names();
    println!("\n== demonstrations (a task's fit over all it holds) ==");
    println!(
        "{:>6} {:>8} {:>12} {:>10} {:>16}",
        "demos", "steps", "upload ms", "fit ms", "fit µs per step"
    );
    for &n in &bench.demos {
        let task = format!("demos-{n}");
        create_task(&mut client, &task, &seeds).await?;
        let demos = crate::demo::record_with_instructor(&door_task(), n, 42).demonstrations;
        let steps: usize = demos.iter().map(|d| d.steps.len()).sum();
        let t = Instant::now();
        for d in &demos {
            client.upload_demo(&task, d, 64).await?;
        }
        let upload = ms(t);
        let (fit_ms, _) = fit(&mut client, &task).await?;
        println!(
            "{n:>6} {steps:>8} {upload:>12.0} {fit_ms:>10.0} {:>16.1}",
            fit_ms * 1e3 / steps as f64
        );
    }
    Ok(())
}
