//! Issue 13 defect 8: overload is bounded. Acting requests beyond `max_pending_acts` waiting
//! get RESOURCE_EXHAUSTED at once (never a hang) and those within it succeed; connections
//! beyond `max_connections` are refused while open ones keep working; a connection without
//! a stream is closed after `idle_timeout_seconds`, one with an open stream is not.

use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::client::Client;
use firl::env::{Color, TaskSpec};
use firl::server::start;
use std::time::{Duration, Instant};
use tokio::io::AsyncReadExt;
use tonic::Code;

/// A call that takes longer than this is a hang, not a slow machine.
const HANG: Duration = Duration::from_secs(60);

async fn ping(client: &mut Client) -> Result<(), tonic::Status> {
    client.acting.ping(pb::PingRequest {}).await.map(drop)
}

/// `n` observations of the 3-door task (instructor demonstrations' steps, cycled).
fn observations(n: usize) -> Vec<pb::Observation> {
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Green, Color::Blue]);
    let demos = firl::demo::record_with_instructor(&spec, 4, 21);
    let steps: Vec<pb::Observation> = demos
        .demonstrations
        .iter()
        .flat_map(|d| d.steps.iter())
        .map(|s| {
            let w = firl::server::convert::pb_demo_step(s);
            pb::Observation {
                observation: w.observation,
                minimal: w.minimal,
                features: w.features,
            }
        })
        .collect();
    steps.iter().cycle().take(n).cloned().collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acts_beyond_the_pending_limit_are_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.act_workers = 1;
    cfg.max_pending_acts = 1;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let mut spec = paper_task_spec("t");
    spec.auto_refit = false;
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .unwrap();
    let demos = firl::demo::record_with_instructor(
        &TaskSpec::open_doors(vec![Color::Red, Color::Green, Color::Blue]),
        1,
        7,
    );
    client
        .upload_demo("t", &demos.demonstrations[0], 64)
        .await
        .unwrap();
    let fitted = client.fit("t").await.unwrap();
    assert_eq!(fitted.state, pb::JobState::Succeeded as i32, "{fitted:?}");
    // Batches of the largest size: each holds the one act slot for a while.
    let batch = pb::ActBatchRequest {
        task: "t".into(),
        observations: observations(4096),
        controller_version: 0,
    };
    let burst = |clients: usize| {
        let batch = batch.clone();
        async move {
            let mut calls = Vec::new();
            for _ in 0..clients {
                let mut c = connect(server.addr).await;
                let b = batch.clone();
                calls.push(tokio::spawn(async move {
                    let t0 = Instant::now();
                    let r = tokio::time::timeout(HANG, c.acting.act_batch(b)).await;
                    (r.expect("an act call hung").map(drop), t0.elapsed())
                }));
            }
            let mut out = Vec::new();
            for call in calls {
                out.push(call.await.unwrap());
            }
            out
        }
    };
    // Within the limit (one acting, one waiting): both succeed.
    for (r, _) in burst(2).await {
        r.unwrap();
    }
    // Twelve at once: one acts, one waits, the others are told at once.
    let results = burst(12).await;
    let (mut ok, mut refused) = (Vec::new(), Vec::new());
    for (r, took) in results {
        match r {
            Ok(()) => ok.push(took),
            Err(s) => {
                assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
                assert!(s.message().contains("max_pending_acts"), "{s:?}");
                refused.push(took);
            }
        }
    }
    println!(
        "12 concurrent ActBatch(4096), 1 act worker, max_pending_acts 1: {} ok in {ok:?}, {} refused in {refused:?}",
        ok.len(),
        refused.len()
    );
    assert!(
        !ok.is_empty() && !refused.is_empty(),
        "ok {ok:?}, refused {refused:?}"
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_max_connections_are_refused_while_open_ones_work() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    cfg.max_connections = 2;
    let server = start(&cfg).await.unwrap();
    let mut a = connect(server.addr).await;
    let mut b = connect(server.addr).await;
    ping(&mut a).await.unwrap();
    ping(&mut b).await.unwrap();
    // A third is accepted and closed at once: connecting or its first call fails, promptly.
    let third = tokio::time::timeout(HANG, async {
        match Client::connect(&format!("http://{}", server.addr)).await {
            Err(e) => format!("connect: {e:#}"),
            Ok(mut c) => format!("ping: {:?}", ping(&mut c).await.expect_err("refused")),
        }
    })
    .await
    .expect("the refused connection hung");
    println!("the connection beyond max_connections: {third}");
    // A raw socket beyond the limit is closed by the server (end of file or reset).
    let mut raw = tokio::net::TcpStream::connect(server.addr).await.unwrap();
    let mut buf = [0u8; 64];
    let read = tokio::time::timeout(HANG, raw.read(&mut buf))
        .await
        .expect("not closed");
    assert!(matches!(read, Ok(0) | Err(_)), "{read:?}");
    // The open ones keep working.
    ping(&mut a).await.unwrap();
    ping(&mut b).await.unwrap();
    // Closing one frees its place.
    drop(b);
    let t0 = Instant::now();
    loop {
        if let Ok(mut c) = Client::connect(&format!("http://{}", server.addr)).await
            && ping(&mut c).await.is_ok()
        {
            break;
        }
        assert!(
            t0.elapsed() < HANG,
            "no connection accepted after one closed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    ping(&mut a).await.unwrap();
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_connection_is_closed_after_the_idle_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    cfg.idle_timeout_seconds = 1;
    let server = start(&cfg).await.unwrap();
    // A connection with an open (quiet) ActStream.
    let mut client = connect(server.addr).await;
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let mut replies = client
        .acting
        .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    // A socket that never sends a byte (what held the file descriptors) is closed.
    let t0 = Instant::now();
    let mut raw = tokio::net::TcpStream::connect(server.addr).await.unwrap();
    let mut buf = [0u8; 64];
    let read = tokio::time::timeout(HANG, async {
        loop {
            // The server's HTTP/2 preface may come first; then the close.
            match raw.read(&mut buf).await {
                Ok(0) => return Ok(0),
                Ok(_) => continue,
                Err(e) => return Err(e),
            }
        }
    })
    .await
    .expect("an idle connection was never closed");
    let took = t0.elapsed();
    println!("an idle connection (idle_timeout_seconds 1) closed after {took:?}: {read:?}");
    assert!(
        took >= Duration::from_secs(1),
        "closed before its timeout: {took:?}"
    );
    // The stream's connection was idle as long, yet still carries the stream.
    tx.send(pb::ActStreamRequest {
        task: "no-such-task".into(),
        observation: None,
        episode_start: true,
        ..Default::default()
    })
    .await
    .unwrap();
    let answer = replies.message().await.expect_err("no such task");
    assert_eq!(answer.code(), Code::NotFound, "{answer:?}");
    server.stop().await.unwrap();
}
