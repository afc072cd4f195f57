//! `firl bench service`: gRPC Act, ActStream and fit latency beside an empty RPC, and Act
//! throughput, against an in-process server on loopback.

use super::percentile;
use crate::env::{Color, TaskSpec};
use std::hint::black_box;
use std::time::Instant;

/// How the bench's client reaches the server.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Transport {
    Plain,
    /// Bearer tokens required; the client sends an operator's.
    Tokens,
    /// TLS (a throwaway CA and server certificate) and bearer tokens.
    TlsTokens,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::Plain => "plain (no tokens, no TLS)",
            Transport::Tokens => "bearer tokens",
            Transport::TlsTokens => "TLS and bearer tokens",
        }
    }
}

/// gRPC latency and throughput against an in-process server on loopback (`firl bench
/// service`), side by side in one run: the floor (Ping, and Act answered by a canned reply),
/// then Act, ActStream, ActBatch and ActSkill, and Ping's and Act's throughput with 8
/// clients, over a plain connection, with bearer tokens, and with TLS and tokens; then, on the
/// plain connection, where the acting work goes, Act while fits run, and fit latency.
pub fn service_bench(requests: usize, seconds: f64) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    println!(
        "in-process server and client on loopback, one tokio runtime ({} worker threads on {} cores)",
        rt.metrics().num_workers(),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    rt.block_on(async move {
        let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
        let mut fit_ms = Vec::new();
        for transport in [Transport::Plain, Transport::Tokens, Transport::TlsTokens] {
            let dir = tempfile_dir()?;
            let (server, mut client) = bench_server(&dir, transport).await?;
            let ms = fit_latencies(&mut client, &spec).await?;
            // What the seeded pool reads (the unseen-cell pool by default: 175 values), so
            // Act needs no session state and measures the stateless path.
            let memory = server.lib.live_controller("bench", 0)?.pool[0]
                .package
                .meta
                .observation
                .memory();
            let obs = crate::client::observation_with(&spec.generate(1), memory);
            println!("== {} ==", transport.label());
            transport_figures(&mut client, &obs, requests, seconds, transport).await?;
            if transport == Transport::Plain {
                fit_ms = ms;
                acting_in_process(&server.lib, &obs, requests)?;
                let mut lat = act_latencies(&mut client, &obs, requests).await?;
                let act = report("Act (unary) idle, again", &mut lat);
                act_while_fitting(&mut client, &obs, requests, act).await?;
                for clients in [1usize, 64] {
                    let n = throughput(&client, clients, seconds, act_call(&obs)).await?;
                    println!("Act throughput, {clients:>2} concurrent clients: {n:>8.0} actions/s");
                }
            }
            server.stop().await?;
            let _ = std::fs::remove_dir_all(&dir);
        }
        println!(
            "fit latency, upload of one demo → new controller version ({} fits, 1–6 demos): p50 {:.1} ms, max {:.1} ms",
            fit_ms.len(),
            percentile(&fit_ms, 0.5),
            fit_ms[fit_ms.len() - 1]
        );
        Ok(())
    })
}

/// One transport's latencies beside its floor, and its 8-client throughput beside Ping's.
async fn transport_figures(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
    seconds: f64,
    transport: Transport,
) -> anyhow::Result<()> {
    use crate::api::v1 as pb;
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        client.acting.ping(pb::PingRequest {}).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let floor = report("Ping (gRPC floor, unary)", &mut lat);
    if transport == Transport::Plain {
        canned_floor(client, obs, requests, seconds).await?;
    }
    let mut lat = act_latencies(client, obs, requests).await?;
    let act = report("Act (unary)", &mut lat);
    let stream = stream_latency(client, obs, requests).await?;
    let batch = batch_latency(client, obs, requests).await?;
    skill_latency(client, obs, requests).await?;
    println!(
        "ratios to the floor: Act {:.2}x, ActStream {:.2}x, ActBatch per observation {:.2}x (targets: Act <= 1.20x, ActStream <= 1.10x)",
        act / floor,
        stream / floor,
        batch / floor
    );
    let pings = throughput(
        client,
        8,
        seconds,
        |mut c: crate::client::Client| async move {
            c.acting.ping(pb::PingRequest {}).await.map(|_| ())
        },
    )
    .await?;
    let acts = throughput(client, 8, seconds, act_call(obs)).await?;
    println!(
        "Act throughput,  8 concurrent clients: {acts:>8.0} actions/s, Ping's {pings:>8.0}/s: {:.2}x (target >= 0.90x)",
        acts / pings
    );
    Ok(())
}

/// Act answered by [`super::canned`]'s server with the reply the real Act gives: gRPC's cost
/// at Act's message sizes without firl's layers or work.
async fn canned_floor(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
    seconds: f64,
) -> anyhow::Result<()> {
    let reply = client.acting.act(act_request(obs)).await?.into_inner();
    let (addr, stop) = super::canned::serve(reply).await?;
    let mut canned =
        crate::client::Client::connect_with(&crate::client::Connect::new(addr.to_string())).await?;
    let mut lat = act_latencies(&mut canned, obs, requests).await?;
    report("  Act, canned reply (tonic)", &mut lat);
    let n = throughput(&canned, 8, seconds, act_call(obs)).await?;
    println!("  Act, canned reply, 8 concurrent clients: {n:>8.0} replies/s");
    let _ = stop.send(());
    Ok(())
}

/// Prints the p50 and p99 of `lat` (µs) under `label`; returns the p50.
fn report(label: &str, lat: &mut [f64]) -> f64 {
    lat.sort_by(f64::total_cmp);
    let (p50, p99) = (percentile(lat, 0.5), percentile(lat, 0.99));
    println!("{label:<32} p50 {p50:>8.1} µs   p99 {p99:>8.1} µs");
    p50
}

/// A server on loopback over `dir` (with an operator's bearer token when `auth`) and a
/// client of it.
async fn bench_server(
    dir: &std::path::Path,
    transport: Transport,
) -> anyhow::Result<(crate::server::Running, crate::client::Client)> {
    let mut cfg = crate::server::ServeConfig {
        listen: "127.0.0.1:0".parse()?,
        data_dir: dir.to_path_buf(),
        ..Default::default()
    };
    let mut token = None;
    if transport != Transport::Plain {
        let (t, entry) =
            crate::server::tokens::create(crate::server::auth::Role::Operator, Some("bench"))?;
        let file = dir.join("tokens");
        std::fs::write(&file, entry.line() + "\n")?;
        cfg.auth.tokens_file = Some(file);
        token = Some(t);
    }
    let mut ca_file = None;
    if transport == Transport::TlsTokens {
        let (cert, key, ca) = throwaway_certificates(dir)?;
        cfg.tls.cert_file = Some(cert);
        cfg.tls.key_file = Some(key);
        ca_file = Some(ca);
    }
    let server = crate::server::start(&cfg).await?;
    let url = match ca_file {
        Some(_) => format!("https://127.0.0.1:{}", server.addr.port()),
        None => server.addr.to_string(),
    };
    let connect = crate::client::Connect {
        token,
        ca_file,
        ..crate::client::Connect::new(url)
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

/// Calls per second from `clients` concurrent clients (clones of `client`, sharing its
/// connection) each calling `call` back to back for `seconds`.
async fn throughput<F, Fut>(
    client: &crate::client::Client,
    clients: usize,
    seconds: f64,
    call: F,
) -> anyhow::Result<f64>
where
    F: Fn(crate::client::Client) -> Fut + Clone + Send + 'static,
    Fut: std::future::Future<Output = Result<(), tonic::Status>> + Send,
{
    let deadline = Instant::now() + std::time::Duration::from_secs_f64(seconds);
    let mut handles = Vec::new();
    for _ in 0..clients {
        let (c, call) = (client.clone(), call.clone());
        handles.push(tokio::spawn(async move {
            let mut n = 0u64;
            while Instant::now() < deadline {
                call(c.clone()).await?;
                n += 1;
            }
            Ok::<u64, anyhow::Error>(n)
        }));
    }
    let mut total = 0;
    for h in handles {
        total += h.await??;
    }
    Ok(total as f64 / seconds)
}

fn act_request(obs: &crate::api::v1::Observation) -> crate::api::v1::ActRequest {
    crate::api::v1::ActRequest {
        task: "bench".into(),
        controller_version: 0,
        observation: Some(obs.clone()),
        ..Default::default()
    }
}

/// One unary Act on the bench task, for [`throughput`].
fn act_call(
    obs: &crate::api::v1::Observation,
) -> impl Fn(
    crate::client::Client,
) -> std::pin::Pin<Box<dyn std::future::Future<Output = Result<(), tonic::Status>> + Send>>
+ Clone
+ Send
+ 'static {
    let request = act_request(obs);
    move |mut c: crate::client::Client| {
        let request = request.clone();
        Box::pin(async move { c.acting.act(request).await.map(|_| ()) })
    }
}

/// Latencies (µs) of `n` sequential unary Act calls on the bench task.
async fn act_latencies(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    n: usize,
) -> anyhow::Result<Vec<f64>> {
    super::act_latencies(client, &act_request(obs), n).await
}

/// Observations per ActBatch call.
const BATCH: usize = 16;

/// The p50 per observation of ActBatch calls of [`BATCH`] observations, reported.
async fn batch_latency(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
) -> anyhow::Result<f64> {
    let request = crate::api::v1::ActBatchRequest {
        task: "bench".into(),
        controller_version: 0,
        observations: vec![obs.clone(); BATCH],
    };
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests.div_ceil(4) {
        let t = Instant::now();
        client.acting.act_batch(request.clone()).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6 / BATCH as f64);
    }
    Ok(report(
        &format!("ActBatch ({BATCH}), per observation"),
        &mut lat,
    ))
}

/// The p50 of unary ActSkill calls on the pool's first skill (one observation), reported.
async fn skill_latency(
    client: &mut crate::client::Client,
    obs: &crate::api::v1::Observation,
    requests: usize,
) -> anyhow::Result<f64> {
    let skill = crate::client::builtin_pool()
        .first()
        .map(|s| s.name.clone())
        .ok_or_else(|| anyhow::anyhow!("the built-in pool is empty"))?;
    let request = crate::api::v1::ActSkillRequest {
        skill,
        version: 0,
        observations: vec![crate::api::v1::Observation {
            observation: obs.observation.clone(),
            ..Default::default()
        }],
    };
    let mut lat = Vec::with_capacity(requests);
    for _ in 0..requests {
        let t = Instant::now();
        client.acting.act_skill(request.clone()).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(report("ActSkill (unary)", &mut lat))
}

/// A throwaway CA and a certificate for 127.0.0.1 signed by it, written to `dir`: the
/// server's certificate and key, and the CA the client trusts.
fn throwaway_certificates(
    dir: &std::path::Path,
) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf, std::path::PathBuf)> {
    use rcgen::{BasicConstraints, CertificateParams, IsCa, Issuer, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "firl bench CA");
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca_params.self_signed(&ca_key)?;
    let issuer = Issuer::new(ca_params, ca_key);
    let mut params = CertificateParams::new(vec!["127.0.0.1".to_string(), "localhost".into()])?;
    params
        .extended_key_usages
        .push(rcgen::ExtendedKeyUsagePurpose::ServerAuth);
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &issuer)?;
    let (cert_file, key_file, ca_file) = (
        dir.join("server.pem"),
        dir.join("server.key"),
        dir.join("ca.pem"),
    );
    std::fs::write(&cert_file, cert.pem())?;
    std::fs::write(&key_file, key.serialize_pem())?;
    std::fs::write(&ca_file, ca_cert.pem())?;
    Ok((cert_file, key_file, ca_file))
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
