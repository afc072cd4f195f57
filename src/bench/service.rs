//! `firl bench service`: gRPC Act, ActStream and fit latency beside an empty RPC, and Act
//! throughput, against an in-process server on loopback.

use crate::env::{Color, TaskSpec};
use std::hint::black_box;
use std::time::Instant;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// gRPC latency and throughput against an in-process server on loopback (`firl bench service`).
/// With `auth`, the server requires bearer tokens and the client sends an operator's, so
/// every figure includes the token check.
pub fn service_bench(requests: usize, seconds: f64, auth: bool) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let dir = tempfile_dir()?;
        let (server, mut client) = bench_server(&dir, auth).await?;
        let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
        let fit_ms = fit_latencies(&mut client, &spec).await?;
        // What the seeded pool reads (the unseen-cell pool by default: 175 values), so Act
        // needs no session state and measures the stateless path.
        let memory = server.lib.live_controller("bench", 0)?.pool[0]
            .package
            .meta
            .observation
            .memory();
        let ep = spec.generate(1);
        let obs = crate::client::observation_with(&ep, memory);
        let mut lat = Vec::with_capacity(requests);
        for _ in 0..requests {
            let t = Instant::now();
            client.acting.ping(crate::api::v1::PingRequest {}).await?;
            lat.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let floor = report("Ping (gRPC floor, unary)", &mut lat);
        acting_in_process(&server.lib, &obs, requests)?;
        let mut lat = act_latencies(&mut client, &obs, requests).await?;
        let act = report("Act (unary)", &mut lat);
        let stream = stream_latency(&mut client, &obs, requests).await?;
        println!(
            "ratios to the floor: Act {:.2}x, ActStream {:.2}x (targets: Act <= 1.20x, ActStream <= 1.10x)",
            act / floor,
            stream / floor
        );
        act_while_fitting(&mut client, &obs, requests, act).await?;
        for clients in [1usize, 8, 64] {
            act_throughput(&client, &obs, clients, seconds).await?;
        }
        println!(
            "fit latency, upload of one demo → new controller version ({} fits, 1–6 demos): p50 {:.1} ms, max {:.1} ms",
            fit_ms.len(),
            percentile(&fit_ms, 0.5),
            fit_ms[fit_ms.len() - 1]
        );
        server.stop().await?;
        let _ = std::fs::remove_dir_all(&dir);
        Ok(())
    })
}

/// Prints the p50 and p99 of `lat` (µs) under `label`; returns the p50.
fn report(label: &str, lat: &mut [f64]) -> f64 {
    lat.sort_by(f64::total_cmp);
    let (p50, p99) = (percentile(lat, 0.5), percentile(lat, 0.99));
    println!("{label:<28} p50 {p50:>8.1} µs   p99 {p99:>8.1} µs");
    p50
}

/// A server on loopback over `dir` (with an operator's bearer token when `auth`) and a
/// client of it.
async fn bench_server(
    dir: &std::path::Path,
    auth: bool,
) -> anyhow::Result<(crate::server::Running, crate::client::Client)> {
    let mut cfg = crate::server::ServeConfig {
        listen: "127.0.0.1:0".parse()?,
        data_dir: dir.to_path_buf(),
        ..Default::default()
    };
    let mut token = None;
    if auth {
        let (t, entry) =
            crate::server::tokens::create(crate::server::auth::Role::Operator, Some("bench"))?;
        let file = dir.join("tokens");
        std::fs::write(&file, entry.line() + "\n")?;
        cfg.auth.tokens_file = Some(file);
        token = Some(t);
    }
    let server = crate::server::start(&cfg).await?;
    let connect = crate::client::Connect {
        token,
        ..crate::client::Connect::new(server.addr.to_string())
    };
    let client = crate::client::Client::connect_with(&connect).await?;
    Ok((server, client))
}

/// Creates the bench task and times each demonstration's upload → StartFit → controller
/// version visible, in ms, sorted.
async fn fit_latencies(
    client: &mut crate::client::Client,
    spec: &TaskSpec,
) -> anyhow::Result<Vec<f64>> {
    use crate::api::v1 as pb;
    let mut task = pb::TaskSpec {
        name: "bench".into(),
        pool: crate::client::builtin_pool(),
        ..Default::default()
    };
    task.observation = Some(pb::ObservationSelection {
        kind: Some(pb::observation_selection::Kind::Minimal(true)),
    });
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(task) })
        .await?;
    let demos = crate::demo::record_with_instructor(spec, 6, 42).demonstrations;
    let mut fit_ms = Vec::new();
    for d in &demos {
        let t = Instant::now();
        client.upload_demo("bench", d, 16).await?;
        client.fit("bench").await?;
        fit_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    fit_ms.sort_by(f64::total_cmp);
    Ok(fit_ms)
}

/// The acting work itself, in process (controller lookup, decode, controller and skill),
/// and where it goes: the controller's forward pass, one skill's, and its network's.
fn acting_in_process(
    lib: &crate::service::Library,
    obs: &crate::api::v1::Observation,
    requests: usize,
) -> anyhow::Result<()> {
    let live = lib.live_controller("bench", 0)?;
    let values = obs.observation.clone();
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        let live = lib.live_controller("bench", 0)?;
        let input = crate::service::ActInput {
            observation: live.decode("observation", &values)?,
            minimal: obs.minimal.clone(),
            features: Vec::new(),
        };
        black_box(live.decide(std::slice::from_ref(&input))?);
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    report("  acting work in process", &mut lat);
    let decoded = live.decode("observation", &values)?;
    let row = obs.minimal.clone();
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        black_box(live.model.weights(&row, 1));
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    report("    of which the controller", &mut lat);
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        black_box(live.pool[0].act(&[&decoded]));
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    report("    of which one skill", &mut lat);
    let skill = &live.pool[0];
    let mut encoded = vec![0f32; skill.package.meta.observation.len()];
    skill
        .package
        .meta
        .observation
        .encode(&decoded, &mut encoded);
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        black_box(skill.forward(&encoded, 1));
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    report("      its forward pass", &mut lat);
    Ok(())
}

/// The p50 of `requests` ActStream steps of one session, reported.
async fn stream_latency(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
) -> anyhow::Result<f64> {
    use crate::api::v1 as pb;
    let mut lat = Vec::with_capacity(requests);
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
    let mut replies = client
        .acting
        .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await?
        .into_inner();
    for k in 0..requests {
        let t = Instant::now();
        tx.send(pb::ActStreamRequest {
            task: "bench".into(),
            observation: Some(obs.clone()),
            episode_start: k == 0,
            ..Default::default()
        })
        .await?;
        replies.message().await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    drop(tx);
    Ok(report("ActStream (per step)", &mut lat))
}

/// Act while fits run back to back in the background (fits use the blocking pool), beside
/// the idle Act p50 `idle`.
async fn act_while_fitting(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
    idle: f64,
) -> anyhow::Result<()> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (mut fitter, flag) = (client.clone(), stop.clone());
    let fits = tokio::spawn(async move {
        let mut n = 0u32;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            fitter.fit("bench").await?;
            n += 1;
        }
        Ok::<u32, anyhow::Error>(n)
    });
    let mut lat = act_latencies(client, obs, requests).await?;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let during = report("Act (unary) while fitting", &mut lat);
    println!(
        "  ({} fits ran meanwhile; {:.2}x the idle Act p50)",
        fits.await??,
        during / idle
    );
    Ok(())
}

/// Unary Acts per second from `clients` concurrent clients for `seconds`, printed.
async fn act_throughput(
    client: &crate::client::Client,
    obs: &crate::api::v1::Observation,
    clients: usize,
    seconds: f64,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + std::time::Duration::from_secs_f64(seconds);
    let mut handles = Vec::new();
    for _ in 0..clients {
        let mut c = client.clone();
        let obs = obs.clone();
        handles.push(tokio::spawn(async move {
            let mut n = 0u64;
            while Instant::now() < deadline {
                c.acting
                    .act(crate::api::v1::ActRequest {
                        task: "bench".into(),
                        controller_version: 0,
                        observation: Some(obs.clone()),
                        ..Default::default()
                    })
                    .await?;
                n += 1;
            }
            Ok::<u64, anyhow::Error>(n)
        }));
    }
    let mut total = 0;
    for h in handles {
        total += h.await??;
    }
    println!(
        "Act throughput, {clients:>2} concurrent clients: {:>8.0} actions/s{}",
        total as f64 / seconds,
        if clients == 8 {
            " (target >= 20000)"
        } else {
            ""
        }
    );
    Ok(())
}

/// Latencies (µs) of `n` sequential unary Act calls on the bench task.
async fn act_latencies(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    n: usize,
) -> anyhow::Result<Vec<f64>> {
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        let request = crate::api::v1::ActRequest {
            task: "bench".into(),
            controller_version: 0,
            observation: Some(obs.clone()),
            ..Default::default()
        };
        client.acting.act(request).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(lat)
}

fn tempfile_dir() -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!(
        "firl-bench-{}-{}",
        std::process::id(),
        crate::records::now_ms()
    ));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
