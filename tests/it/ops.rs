//! Issue 13, operations: Prometheus metrics scraped over loopback count what the calls did;
//! `firl admin backup` / `restore` carry a data directory to a new one that serves the same
//! skills, tasks, controllers and actions, and refuse a tampered backup naming the entry.

use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::client::{Client, builtin_pool, observation, observation_with};
use firl::env::memory::MemoryInputs;
use firl::env::{Color, TaskSpec};
use firl::server::start;
use std::collections::HashMap;
use std::path::Path;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn minimal_task(name: &str) -> pb::TaskSpec {
    pb::TaskSpec {
        auto_refit: false,
        ..super::service::paper_task_spec(name)
    }
}

fn doors() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue])
}

/// Creates `task` over the built-in pool, uploads one instructor demonstration and fits it
/// (watched to SUCCEEDED); returns the job's id.
pub(super) async fn teach(client: &mut Client, task: &str) -> String {
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(minimal_task(task)),
        })
        .await
        .unwrap();
    let demo = firl::demo::record_with_instructor(&doors(), 1, 77)
        .demonstrations
        .remove(0);
    client.upload_demo(task, &demo, 16).await.unwrap();
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: task.into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    let mut watch = client
        .fits
        .watch_job(pb::GetJobRequest { id: job.id })
        .await
        .unwrap()
        .into_inner();
    let mut last = None;
    while let Some(j) = watch.message().await.unwrap() {
        last = Some(j);
    }
    let last = last.unwrap();
    assert_eq!(last.state, pb::JobState::Succeeded as i32, "{last:?}");
    last.id
}

fn act(task: &str, seed: u64) -> pb::ActRequest {
    pb::ActRequest {
        task: task.into(),
        controller_version: 0,
        observation: Some(observation(&doors().generate(seed))),
        ..Default::default()
    }
}

/// `GET path` over HTTP/1.1 on loopback: (status line, body).
pub(super) async fn http_get(addr: std::net::SocketAddr, path: &str) -> (String, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(
        format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).await.unwrap();
    let (head, body) = raw.split_once("\r\n\r\n").unwrap();
    (head.lines().next().unwrap().to_string(), body.to_string())
}

/// Samples of the text exposition: `name{labels}` → value.
pub(super) fn samples(text: &str) -> HashMap<String, f64> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| {
            let (k, v) = l.rsplit_once(' ').unwrap();
            (k.to_string(), v.parse().unwrap())
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_calls_codes_acting_fits_and_storage() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.metrics_listen = Some("127.0.0.1:0".parse().unwrap());
    let server = start(&cfg).await.unwrap();
    let maddr = server.metrics_addr.expect("metrics are served");
    assert!(maddr.ip().is_loopback());
    let mut client = connect(server.addr).await;
    teach(&mut client, "doors").await;

    client.acting.act(act("doors", 1)).await.unwrap();
    client.acting.act(act("doors", 2)).await.unwrap();
    let mut bad = act("doors", 3);
    bad.observation.as_mut().unwrap().observation[3] = 2.5;
    let refused = client.acting.act(bad).await.unwrap_err();
    assert_eq!(refused.code(), tonic::Code::InvalidArgument);
    let missing = client.acting.act(act("no-such-task", 1)).await.unwrap_err();
    assert_eq!(missing.code(), tonic::Code::NotFound);
    client
        .acting
        .act_batch(pb::ActBatchRequest {
            task: "doors".into(),
            controller_version: 0,
            // ActBatch is stateless: it gets the record the seeded skills read with the image.
            observations: (0..5)
                .map(|s| observation_with(&doors().generate(s), MemoryInputs::DoorsAndUnseen))
                .collect(),
        })
        .await
        .unwrap();
    let steps: Vec<pb::ActStreamRequest> = (0..3)
        .map(|s| pb::ActStreamRequest {
            task: "doors".into(),
            observation: Some(observation(&doors().generate(10 + s))),
            episode_start: s == 0,
            ..Default::default()
        })
        .collect();
    let mut replies = client
        .acting
        .act_stream(tokio_stream::iter(steps))
        .await
        .unwrap()
        .into_inner();
    let mut n = 0;
    while replies.message().await.unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, 3);

    let (status, text) = http_get(maddr, "/metrics").await;
    assert!(status.contains("200"), "{status}");
    let m = samples(&text);
    let get = |k: &str| {
        *m.get(k)
            .unwrap_or_else(|| panic!("no sample {k} in\n{text}"))
    };
    let handled = |method: &str, code: &str| {
        let (service, method) = method.split_once('/').unwrap();
        get(&format!(
            r#"firl_grpc_server_handled_total{{grpc_code="{code}",grpc_method="{method}",grpc_service="{service}"}}"#
        ))
    };
    assert_eq!(handled("firl.v1.Acting/Act", "OK"), 2.0);
    assert_eq!(handled("firl.v1.Acting/Act", "INVALID_ARGUMENT"), 1.0);
    assert_eq!(handled("firl.v1.Acting/Act", "NOT_FOUND"), 1.0);
    assert_eq!(handled("firl.v1.Acting/ActBatch", "OK"), 1.0);
    assert_eq!(handled("firl.v1.Tasks/CreateTask", "OK"), 1.0);
    assert_eq!(
        handled("firl.v1.Demonstrations/UploadDemonstration", "OK"),
        1.0
    );
    assert_eq!(handled("firl.v1.Fits/StartFit", "OK"), 1.0);
    assert_eq!(
        get(
            r#"firl_grpc_server_handling_seconds_count{grpc_method="Act",grpc_service="firl.v1.Acting"}"#
        ),
        4.0
    );
    // Latency of answered acting requests only (the two refusals are not in it).
    assert_eq!(get(r#"firl_act_seconds_count{rpc="Act"}"#), 2.0);
    assert_eq!(get(r#"firl_act_seconds_count{rpc="ActBatch"}"#), 1.0);
    assert_eq!(get(r#"firl_act_seconds_count{rpc="ActStream"}"#), 3.0);
    assert_eq!(get(r#"firl_fits_total{state="SUCCEEDED"}"#), 1.0);
    assert_eq!(
        get(r#"firl_fit_duration_seconds_count{state="SUCCEEDED"}"#),
        1.0
    );
    assert!(get(r#"firl_fit_duration_seconds_sum{state="SUCCEEDED"}"#) > 0.0);
    assert_eq!(get(r#"firl_task_pool_size{task="doors"}"#), 6.0);
    assert_eq!(get("firl_blobs"), 6.0, "the six seeded skills' weights");
    assert_eq!(
        get("firl_blob_bytes"),
        walk(&dir.path().join("blobs")) as f64
    );
    assert!(get("firl_store_disk_bytes") > 0.0);

    let (status, _) = http_get(maddr, "/other").await;
    assert!(status.contains("404"), "{status}");
    server.stop().await.unwrap();
    assert!(
        tokio::net::TcpStream::connect(maddr).await.is_err(),
        "the metrics port closes with the server"
    );
}

fn walk(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                walk(&e.path())
            } else {
                e.metadata().unwrap().len()
            }
        })
        .sum()
}

fn firl(args: &[&str]) -> (bool, String) {
    let out = super::bin::output_in(None, args);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Everything a client can read back that a restore must keep.
async fn served_state(client: &mut Client) -> Vec<String> {
    let mut out = Vec::new();
    for name in builtin_pool().into_iter().map(|r| r.name) {
        let r = client
            .skills
            .get_skill(pb::GetSkillRequest {
                name,
                version: 0,
                include_weights: true,
            })
            .await
            .unwrap()
            .into_inner();
        let sha = firl::policy::skill::sha256_hex(&r.weights);
        let mut skill = r.skill.unwrap();
        let labels: std::collections::BTreeMap<_, _> = skill.labels.drain().collect();
        out.push(format!("{skill:?} labels {labels:?} weights {sha}"));
    }
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    out.push(format!("{task:?}"));
    let controller = client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: "doors".into(),
            version: 0,
        })
        .await
        .unwrap()
        .into_inner();
    out.push(format!("{controller:?}"));
    for seed in 0..8 {
        let mut a = client
            .acting
            .act(act("doors", seed))
            .await
            .unwrap()
            .into_inner();
        // Sealed with the data directory's session key, which a backup does not carry (a
        // restored directory gets a new one): the state's record is compared, not its seal.
        a.session_state
            .truncate(a.session_state.len().saturating_sub(32));
        a.session_state.drain(..a.session_state.len().min(5));
        out.push(format!("{a:?}"));
    }
    out
}

/// Rewrites a backup with one byte of entry `path` flipped (its manifest left as it was).
fn tamper(from: &Path, to: &Path, path: &str) {
    let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(
        std::fs::File::open(from).unwrap(),
    ));
    let out = flate2::write::GzEncoder::new(
        std::fs::File::create(to).unwrap(),
        flate2::Compression::fast(),
    );
    let mut builder = tar::Builder::new(out);
    let mut found = false;
    for entry in archive.entries().unwrap() {
        let mut entry = entry.unwrap();
        let name = entry.path().unwrap().to_string_lossy().into_owned();
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut entry, &mut bytes).unwrap();
        if name == path {
            let mid = bytes.len() / 2;
            bytes[mid] ^= 0x01;
            found = true;
        }
        let mut header = entry.header().clone();
        builder.append_data(&mut header, &name, &bytes[..]).unwrap();
    }
    builder.into_inner().unwrap().finish().unwrap();
    assert!(found, "no entry {path}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn backup_and_restore_carry_skills_tasks_controllers_and_actions() {
    let work = tempfile::tempdir().unwrap();
    let (src, restored, backup) = (
        work.path().join("src"),
        work.path().join("restored"),
        work.path().join("firl.backup.tar.gz"),
    );
    let server = start(&config(&src)).await.unwrap();
    let mut client = connect(server.addr).await;
    let first_job = teach(&mut client, "doors").await;
    let before = served_state(&mut client).await;

    // The database is locked to the running server: the backup refuses, naming why.
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (ok, text) = firl(&[
        "admin",
        "backup",
        "--data-dir",
        &s(&src),
        "--out",
        &s(&backup),
    ]);
    assert!(!ok && text.contains("stop it first"), "{text}");
    assert!(!backup.exists());
    server.stop().await.unwrap();

    let (ok, text) = firl(&[
        "admin",
        "backup",
        "--data-dir",
        &s(&src),
        "--out",
        &s(&backup),
    ]);
    assert!(ok, "{text}");
    let line = |words: &[&str]| {
        text.lines()
            .any(|l| l.split_whitespace().collect::<Vec<_>>() == words)
    };
    assert!(line(&["blobs", "6"]), "{text}");
    assert!(line(&["tree", "controllers", "1", "records"]), "{text}");
    // An existing file is never overwritten.
    let (ok, text) = firl(&[
        "admin",
        "backup",
        "--data-dir",
        &s(&src),
        "--out",
        &s(&backup),
    ]);
    assert!(!ok && text.contains("exists"), "{text}");

    // Tampered entries are refused by name, and nothing is written.
    let first_blob = {
        let store = firl::store::Store::open_existing(&src).unwrap();
        store.blobs.list().unwrap()[0].clone()
    };
    for entry in ["db/controllers".to_string(), format!("blobs/{first_blob}")] {
        let bad = work.path().join("tampered.tar.gz");
        tamper(&backup, &bad, &entry);
        let (ok, text) = firl(&[
            "admin",
            "restore",
            "--from",
            &s(&bad),
            "--data-dir",
            &s(&restored),
        ]);
        assert!(!ok, "{text}");
        assert!(
            text.contains(&format!("entry {entry}: ")) && text.contains("the manifest says"),
            "{text}"
        );
        assert!(!restored.exists(), "nothing written for {entry}");
    }
    // A non-empty target is refused.
    std::fs::create_dir_all(&restored).unwrap();
    std::fs::write(restored.join("keep.txt"), b"x").unwrap();
    let (ok, text) = firl(&[
        "admin",
        "restore",
        "--from",
        &s(&backup),
        "--data-dir",
        &s(&restored),
    ]);
    assert!(!ok && text.contains("not empty"), "{text}");
    std::fs::remove_file(restored.join("keep.txt")).unwrap();

    // Into the (now empty) directory: checked, restored and verified.
    let (ok, text) = firl(&[
        "admin",
        "restore",
        "--from",
        &s(&backup),
        "--data-dir",
        &s(&restored),
    ]);
    assert!(ok, "{text}");
    assert!(text.contains("no problems found"), "{text}");
    let (ok, text) = firl(&["admin", "verify", "--data-dir", &s(&restored)]);
    assert!(ok, "{text}");

    let mut cfg = config(&restored);
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let after = served_state(&mut client).await;
    assert_eq!(before, after);
    // The restored server goes on where the original stopped (counters are in the backup).
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "doors".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    assert_ne!(
        job.id, first_job,
        "job ids continue from the backup's counter"
    );
    server.stop().await.unwrap();
}
