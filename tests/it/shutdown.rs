//! Issue 13 defect 6: shutdown is bounded. With streams held open (an idle ActStream, a
//! half-sent upload, a WatchJob on a long fit) the server stops within the grace period + 1 s,
//! the streams end with UNAVAILABLE "server shutting down", and the interrupted fit's job is
//! stored QUEUED and runs to SUCCEEDED after a restart; `firl serve` exits on SIGTERM likewise.

use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::client::Client;
use firl::env::{Color, TaskSpec};
use firl::records::{JobRecord, JobStateRecord};
use firl::server::start;
use firl::store::Store;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

/// The contract is grace + 1 s; the ceiling leaves room for a loaded machine.
const SLACK: Duration = Duration::from_secs(3);

fn assert_shutting_down(what: &str, s: &tonic::Status) {
    assert_eq!(s.code(), Code::Unavailable, "{what}: {s:?}");
    assert!(
        s.message().contains("server shutting down"),
        "{what}: {s:?}"
    );
}

/// An ActStream with nothing sent: its session waits for a first message for ever.
async fn idle_act_stream(
    client: &mut Client,
) -> (
    mpsc::Sender<pb::ActStreamRequest>,
    tonic::Streaming<pb::ActResponse>,
) {
    let (tx, rx) = mpsc::channel(1);
    let replies = client
        .acting
        .act_stream(ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    (tx, replies)
}

/// A task whose fit takes seconds (two 512-wide hidden layers over five demonstrations).
pub(super) async fn slow_task(client: &mut Client) {
    let spec = pb::TaskSpec {
        name: "slow".into(),
        description: String::new(),
        pool: firl::client::builtin_pool(),
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit: Some(pb::FitConfig {
            loss: pb::Loss::Plain as i32,
            hidden: vec![512, 512],
            ..Default::default()
        }),
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    };
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .unwrap();
    let demos = firl::demo::record_with_instructor(
        &TaskSpec::open_doors(vec![Color::Red, Color::Green, Color::Blue]),
        5,
        11,
    );
    for demo in &demos.demonstrations {
        client.upload_demo("slow", demo, 64).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_ends_open_streams_and_requeues_the_fit_within_the_grace_period() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.shutdown_grace_seconds = 1;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    slow_task(&mut client).await;

    // An idle ActStream, on a connection of its own.
    let (_act_tx, mut act_replies) = idle_act_stream(&mut connect(server.addr).await).await;
    // A half-sent upload: the header and one chunk of steps, then nothing more.
    let (up_tx, up_rx) = mpsc::channel(4);
    let demo = firl::demo::record_with_instructor(&TaskSpec::open_doors(vec![Color::Red]), 1, 3)
        .demonstrations
        .remove(0);
    up_tx
        .send(pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: "slow".into(),
                description: String::new(),
                feature_names: Vec::new(),
                ..Default::default()
            }),
            steps: demo.steps[..4]
                .iter()
                .map(firl::server::convert::pb_demo_step)
                .collect(),
        })
        .await
        .unwrap();
    let mut uploader = connect(server.addr).await;
    let upload = tokio::spawn(async move {
        uploader
            .demos
            .upload_demonstration(ReceiverStream::new(up_rx))
            .await
    });
    // Let the upload's first message reach its handler.
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Then the fit, stopped as soon as it runs (a fast machine ends it within a second), with
    // a WatchJob on it.
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "slow".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    let mut watch = client
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    while let Some(j) = watch.message().await.unwrap() {
        if j.state != pb::JobState::Queued as i32 {
            assert_eq!(j.state, pb::JobState::Running as i32, "{j:?}");
            break;
        }
    }

    let t0 = Instant::now();
    // Bounded here too, so a server held open fails the test instead of hanging it.
    tokio::time::timeout(Duration::from_secs(30), server.stop())
        .await
        .expect("stop() did not return")
        .unwrap();
    let took = t0.elapsed();
    println!("stop() with three open streams and a running fit, grace 1 s: {took:?}");
    assert!(took < Duration::from_secs(1) + SLACK, "stop took {took:?}");

    let act_end = act_replies
        .message()
        .await
        .expect_err("the ActStream ends in error");
    assert_shutting_down("ActStream", &act_end);
    let up_end = upload.await.unwrap().expect_err("the upload is refused");
    assert_shutting_down("UploadDemonstration", &up_end);
    drop(up_tx);
    let watch_end = loop {
        match watch.message().await {
            Ok(Some(j)) => assert_ne!(j.state, pb::JobState::Succeeded as i32, "{j:?}"),
            Ok(None) => panic!("WatchJob ended without an error"),
            Err(s) => break s,
        }
    };
    assert_shutting_down("WatchJob", &watch_end);

    // The fit went back to the queue, and nothing of the half-sent upload was stored.
    let id = firl::server::convert::job_id("id", &job.id).unwrap();
    {
        let store = Store::open(dir.path()).unwrap();
        let stored: JobRecord = store.job(id).unwrap().unwrap();
        assert_eq!(stored.state, JobStateRecord::Queued, "{stored:?}");
    }
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let done = client.wait(&job.id).await.unwrap();
    assert_eq!(done.state, pb::JobState::Succeeded as i32, "{done:?}");
    let demos = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest {
            task: "slow".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(demos.demonstrations.len(), 5);
    server.stop().await.unwrap();
}

/// `firl serve` with an idle ActStream exits on SIGTERM within the grace period + 1 s, the
/// stream ending with UNAVAILABLE.
#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn firl_serve_exits_on_sigterm_with_an_idle_stream_open() {
    use std::io::BufRead;
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--no-seed",
            "--data-dir",
        ])
        .arg(dir.path())
        .env("FIRL_SHUTDOWN_GRACE_SECONDS", "1")
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let addr = loop {
        let line = lines.next().expect("firl serve logs its address").unwrap();
        if line.contains("firl serving") {
            let at = line.find("addr=").expect("the address in the log") + 5;
            let addr: std::net::SocketAddr = line[at..]
                .split_whitespace()
                .next()
                .unwrap()
                .parse()
                .unwrap();
            break addr;
        }
    };
    // Keep draining the log so the server never blocks on a full pipe.
    let log = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
    let mut client = connect(addr).await;
    let (_tx, mut replies) = idle_act_stream(&mut client).await;
    let t0 = Instant::now();
    // SAFETY: sending a signal to the child this test spawned.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(1) + SLACK + Duration::from_secs(5) {
            child.kill().unwrap();
            panic!("firl serve still running {:?} after SIGTERM", t0.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let took = t0.elapsed();
    println!("firl serve exit after SIGTERM with an idle ActStream, grace 1 s: {took:?}");
    let log = log.join().unwrap().join("\n");
    assert!(status.success(), "{status:?}\n{log}");
    assert!(
        took < Duration::from_secs(1) + SLACK,
        "took {took:?}\n{log}"
    );
    let end = replies
        .message()
        .await
        .expect_err("the stream ends in error");
    assert_shutting_down("ActStream", &end);
}
