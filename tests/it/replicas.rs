//! Replicas sharing one library through etcd: two real servers on one etcd member (its own,
//! so it can be stopped), a client of each. A fit on one is watched and acted with on the
//! other; while etcd is down the replicas report NOT_SERVING, refuse writes with
//! UNAVAILABLE and go on acting from their caches; when it is back nothing acknowledged is
//! lost.

use super::bin::ServerProcess;
use super::etcd::cluster;
use super::ops::teach;
use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::client::{Client, observation};
use firl::env::{Color, TaskSpec};
use firl::server::{ServeConfig, start};
use firl::store::etcd::EtcdOptions;
use std::time::{Duration, Instant};
use tonic_health::pb::health_check_response::ServingStatus;

fn replica(dir: &std::path::Path, etcd: &EtcdOptions) -> ServeConfig {
    ServeConfig {
        etcd: Some(etcd.clone()),
        ..config(dir)
    }
}

fn act(task: &str, seed: u64) -> pb::ActRequest {
    pb::ActRequest {
        task: task.into(),
        controller_version: 0,
        observation: Some(observation(
            &TaskSpec::open_doors(vec![Color::Red, Color::Blue]).generate(seed),
        )),
        ..Default::default()
    }
}

async fn health(addr: std::net::SocketAddr) -> i32 {
    health_of(addr, "").await
}

async fn health_of(addr: std::net::SocketAddr, service: &str) -> i32 {
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    tonic_health::pb::health_client::HealthClient::new(channel)
        .check(tonic_health::pb::HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status
}

/// Waits (at most `within`) until the replica's health is `want`.
async fn health_becomes(addr: std::net::SocketAddr, want: ServingStatus, within: Duration) {
    let deadline = Instant::now() + within;
    loop {
        if health(addr).await == want as i32 {
            return;
        }
        assert!(Instant::now() < deadline, "health never became {want:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn jobs_of(client: &mut Client, task: &str) -> Vec<pb::Job> {
    client
        .fits
        .list_jobs(pb::ListJobsRequest { task: task.into() })
        .await
        .unwrap()
        .into_inner()
        .jobs
}

async fn refit(client: &mut Client, task: &str) -> pb::Job {
    client
        .fits
        .start_fit(pb::StartFitRequest {
            task: task.into(),
            force: true,
        })
        .await
        .unwrap()
        .into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_share_fits_acting_and_survive_an_etcd_restart() {
    let mut members = cluster(1);
    let mut etcd = EtcdOptions::new(vec![members[0].client_url.clone()]);
    etcd.prefix = "replicas".into();
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let a = start(&replica(dir_a.path(), &etcd)).await.unwrap();
    let b = start(&replica(dir_b.path(), &etcd)).await.unwrap();
    let (mut ca, mut cb) = (connect(a.addr).await, connect(b.addr).await);

    // Both seeded the built-in pool into the one library: each skill once.
    let skills = cb
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .skills;
    assert_eq!(skills.len(), 6, "{skills:?}");
    assert!(skills.iter().all(|s| s.version == 1), "{skills:?}");

    // Taught on A; B acts with A's controller.
    teach(&mut ca, "doors").await;
    let reply = cb.acting.act(act("doors", 1)).await.unwrap().into_inner();
    assert_eq!(reply.controller_version, 1);
    // An episode's unary steps may land on either replica: what B sealed, A opens.
    assert!(
        !reply.session_state.is_empty(),
        "the pool reads door memory"
    );
    let mut next = act("doors", 1);
    next.session_state = reply.session_state;
    next.executed_action = Some(reply.action);
    ca.acting.act(next).await.unwrap();

    // A refit started on A, watched on B to its end; B's next episode acts with it.
    let job = refit(&mut ca, "doors").await;
    let mut watch = cb
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    while let Some(j) = watch.message().await.unwrap() {
        seen.push(j.state);
    }
    assert_eq!(
        seen.last().copied(),
        Some(pb::JobState::Succeeded as i32),
        "{seen:?}"
    );
    let ended = Instant::now();
    let mut polls = 0;
    loop {
        let r = cb.acting.act(act("doors", 2)).await.unwrap().into_inner();
        polls += 1;
        if r.controller_version == 2 {
            break;
        }
        assert!(
            ended.elapsed() < Duration::from_secs(10),
            "B never acted with controller 2"
        );
    }
    println!(
        "replica B acted with A's new controller {:.1} ms after B's watcher saw the job end ({polls} acts)",
        ended.elapsed().as_secs_f64() * 1e3
    );
    // A acts with it too (its cache follows its own writes through the watch as well).
    loop {
        let r = ca.acting.act(act("doors", 2)).await.unwrap().into_inner();
        if r.controller_version == 2 {
            break;
        }
        assert!(
            ended.elapsed() < Duration::from_secs(10),
            "A never acted with controller 2"
        );
    }
    // An automatic refit queued on one replica (a pool edit on B) runs and ends.
    ca.tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(super::service::paper_task_spec("auto")),
        })
        .await
        .unwrap();
    let demo = firl::demo::record_with_instructor(
        &TaskSpec::open_doors(vec![Color::Red, Color::Blue]),
        1,
        77,
    )
    .demonstrations
    .remove(0);
    ca.upload_demo("auto", &demo, 16).await.unwrap();
    assert_eq!(
        ca.fit("auto").await.unwrap().state,
        pb::JobState::Succeeded as i32
    );
    let mut pool = super::service::paper_task_spec("x").pool;
    pool.reverse();
    cb.tasks
        .update_pool(pb::UpdatePoolRequest {
            task: "auto".into(),
            pool,
        })
        .await
        .unwrap();
    let refit_job = jobs_of(&mut cb, "auto")
        .await
        .into_iter()
        .find(|j| j.trigger == "auto-refit")
        .expect("the pool edit queued a refit");
    let ended = ca.wait(&refit_job.id).await.unwrap();
    assert_eq!(ended.state, pb::JobState::Succeeded as i32, "{ended:?}");

    // One episode reported to both replicas at once is counted once.
    let report = pb::ReportEpisodeRequest {
        task: "doors".into(),
        controller_version: 2,
        episode: Some(pb::EpisodeEnd {
            episode_id: "sent-to-both".into(),
            success: true,
            total_return: 1.0,
            steps: 12,
            ..Default::default()
        }),
    };
    let (ra, rb) = tokio::join!(
        ca.acting.report_episode(report.clone()),
        cb.acting.report_episode(report)
    );
    let (ra, rb) = (ra.unwrap().into_inner(), rb.unwrap().into_inner());
    assert!(ra.recorded ^ rb.recorded, "counted once: {ra:?} {rb:?}");
    // Each fit ran once: two jobs, two controllers.
    let jobs = jobs_of(&mut cb, "doors").await;
    assert_eq!(jobs.len(), 2, "{jobs:?}");

    // etcd stops: NOT_SERVING, writes UNAVAILABLE, acting from the caches goes on.
    members[0].kill();
    health_becomes(b.addr, ServingStatus::NotServing, Duration::from_secs(20)).await;
    // Acting answers from memory, and says so.
    assert_eq!(
        health_of(b.addr, "firl.v1.Acting").await,
        ServingStatus::Serving as i32
    );
    assert_eq!(
        health_of(b.addr, "firl.v1.Tasks").await,
        ServingStatus::NotServing as i32
    );
    let err = cb
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(super::service::paper_task_spec("while-down")),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unavailable, "{err:?}");
    let reply = ca.acting.act(act("doors", 3)).await.unwrap().into_inner();
    assert_eq!(reply.controller_version, 2);

    // Back: SERVING, writes work, and everything acknowledged is there.
    members[0].restart().unwrap();
    health_becomes(b.addr, ServingStatus::Serving, Duration::from_secs(30)).await;
    health_becomes(a.addr, ServingStatus::Serving, Duration::from_secs(30)).await;
    cb.tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(super::service::paper_task_spec("after")),
        })
        .await
        .unwrap();
    let task = ca
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, 2);
    a.stop().await.unwrap();
    b.stop().await.unwrap();
}

/// Two `firl serve` processes on one etcd; the one running a fit is killed with SIGKILL
/// mid-fit. Its lease expires, the other takes the job over, and the job ends once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_whose_replica_is_killed_ends_once_on_another() {
    let members = cluster(1);
    let store = format!(
        "etcd://{}/killed",
        members[0].client_url.trim_start_matches("http://")
    );
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let a = ServerProcess::start_with(dir_a.path(), &["--store", &store]);
    let b = ServerProcess::start_with(dir_b.path(), &["--store", &store]);
    let mut ca = connect(a.addr.parse().unwrap()).await;
    let mut cb = connect(b.addr.parse().unwrap()).await;
    ca.tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(pb::TaskSpec {
                auto_refit: false,
                ..super::service::paper_task_spec("doors")
            }),
        })
        .await
        .unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let demo = firl::demo::record_with_instructor(&spec, 1, 77)
        .demonstrations
        .remove(0);
    ca.upload_demo("doors", &demo, 16).await.unwrap();
    let job = refit(&mut ca, "doors").await;
    // Killed as soon as it runs on A.
    let mut watch = ca
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let mut state = job.state;
    while state != pb::JobState::Running as i32 {
        state = watch.message().await.unwrap().expect("the job runs").state;
    }
    a.sigkill();
    let killed = Instant::now();

    // B sees the job end, taken over once A's lease expired.
    let last = cb.wait(&job.id).await.unwrap();
    assert_eq!(last.state, pb::JobState::Succeeded as i32, "{last:?}");
    println!(
        "job {} ended on the surviving replica {:.1} s after its replica was killed",
        job.id,
        killed.elapsed().as_secs_f64()
    );
    let jobs = jobs_of(&mut cb, "doors").await;
    assert_eq!(jobs.len(), 1, "{jobs:?}");
    let task = cb
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, last.controller_version);
    let reply = cb.acting.act(act("doors", 5)).await.unwrap().into_inner();
    assert_eq!(reply.controller_version, last.controller_version);
    drop(b);
}

/// A sled library migrated to etcd answers Act as it did, opens the session states it
/// sealed, verifies and backs up from etcd, and restores from that backup to sled.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_library_migrated_from_sled_serves_the_same_act_answers() {
    let sled_dir = tempfile::tempdir().unwrap();
    let server = start(&config(sled_dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    teach(&mut client, "doors").await;
    let mut before = Vec::new();
    for seed in 0..20 {
        before.push(
            client
                .acting
                .act(act("doors", seed))
                .await
                .unwrap()
                .into_inner(),
        );
    }
    server.stop().await.unwrap();

    let url = format!(
        "etcd://{}/migrated",
        super::etcd::fresh_library().endpoints[0].trim_start_matches("http://")
    );
    let dir = sled_dir.path().to_str().unwrap().to_string();
    let out = super::bin::succeeds(&["admin", "migrate", "--from", &dir, "--to", &url]);
    assert!(
        out.contains("session keys") && out.contains("copied"),
        "{out}"
    );
    println!("{out}");
    let again = super::bin::fails(&["admin", "migrate", "--from", &dir, "--to", &url]);
    assert!(again.contains("not empty"), "{again}");

    let etcd = EtcdOptions::from_url(&url).unwrap();
    let replica_dir = tempfile::tempdir().unwrap();
    let server = start(&replica(replica_dir.path(), &etcd)).await.unwrap();
    let mut client = connect(server.addr).await;
    for (seed, old) in before.iter().enumerate() {
        let now = client
            .acting
            .act(act("doors", seed as u64))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (now.action, &now.weights, now.controller_version),
            (old.action, &old.weights, old.controller_version),
            "seed {seed}"
        );
    }
    // A state sealed by the sled server opens here (its session keys came along).
    let mut next = act("doors", 0);
    next.session_state = before[0].session_state.clone();
    next.executed_action = Some(before[0].action);
    client.acting.act(next).await.unwrap();
    server.stop().await.unwrap();

    let verified = super::bin::succeeds(&["admin", "verify", "--store", &url]);
    assert!(verified.contains("firl admin verify"), "{verified}");
    let backups = tempfile::tempdir().unwrap();
    let archive = backups.path().join("library.tar.gz");
    let archive = archive.to_str().unwrap();
    super::bin::succeeds(&["admin", "backup", "--store", &url, "--out", archive]);
    let restored = backups.path().join("restored");
    super::bin::succeeds(&[
        "admin",
        "restore",
        "--from",
        archive,
        "--data-dir",
        restored.to_str().unwrap(),
    ]);
}

/// `firl bench cluster` in a short form (docs/benchmarks.md shows the full one): every phase
/// runs and passes its own checks (a fit ends once, no acknowledged write lost).
#[test]
fn firl_bench_cluster_runs_in_a_short_form() {
    let mut cmd = super::bin::command();
    cmd.args(["bench", "cluster", "--replicas", "2", "--members", "3"])
        .args(["--updates", "3", "--cycles", "1", "--seconds", "0.2"])
        .env("FIRL_ETCD", super::etcd::etcd_binary());
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    for line in [
        "propagation, a new controller on replica 0",
        "ended once: true",
        "0 lost",
        "Act throughput by replicas",
    ] {
        assert!(stdout.contains(line), "{line}: {stdout}");
    }
}

/// Two replicas queue the same task's automatic refit at the same moment, many times over:
/// each time exactly one job is stored and both get it; once it has started, the next
/// change queues a refit of its own.
#[test]
fn refits_queued_on_two_replicas_at_once_are_one_job() {
    use firl::records::{JobRecord, JobStateRecord};
    let place = super::etcd::Place::new(super::etcd::Backend::Etcd);
    let (a, b) = (place.open().unwrap(), place.open().unwrap());
    let refit = |store: &firl::store::Store| JobRecord {
        id: store.next_job_id().unwrap(),
        task: "doors".into(),
        state: JobStateRecord::Queued,
        epoch: 0,
        loss: 0.0,
        controller_version: 0,
        error: String::new(),
        trigger: "auto-refit".into(),
        created_ms: 0,
        finished_ms: 0,
        force: false,
        report: None,
    };
    for round in 0..20 {
        let (ja, jb) = (refit(&a), refit(&b));
        let (ra, rb) = std::thread::scope(|s| {
            let ta = s.spawn(|| a.queue_refit(&ja).unwrap());
            let tb = s.spawn(|| b.queue_refit(&jb).unwrap());
            (ta.join().unwrap(), tb.join().unwrap())
        });
        // One of the two was stored; the other got it back.
        let stored = match (&ra, &rb) {
            (None, Some(j)) => {
                assert_eq!(j.id, ja.id, "round {round}");
                ja.clone()
            }
            (Some(j), None) => {
                assert_eq!(j.id, jb.id, "round {round}");
                jb.clone()
            }
            other => panic!("round {round}: {other:?}"),
        };
        let queued: Vec<_> = a
            .jobs()
            .unwrap()
            .into_iter()
            .filter(|j| j.state == JobStateRecord::Queued)
            .collect();
        assert_eq!(queued, vec![stored.clone()], "round {round}");
        // It starts: later changes need a refit of their own.
        let mut running = stored.clone();
        running.state = JobStateRecord::Running;
        a.put_job(&running).unwrap();
        a.refit_started("doors", running.id).unwrap();
        let next = refit(&b);
        assert!(b.queue_refit(&next).unwrap().is_none(), "round {round}");
        let mut done = next.clone();
        done.state = JobStateRecord::Succeeded;
        b.put_job(&done).unwrap();
        running.state = JobStateRecord::Succeeded;
        a.put_job(&running).unwrap();
    }
}

/// Outcomes reported on a replica that does not lead reach the elected leader, which makes
/// the canary's decision; when the leader goes, the other replica wins the election and
/// decides what was reported meanwhile.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn canary_decisions_are_made_by_the_elected_leader_and_survive_its_loss() {
    let members = cluster(1);
    let mut etcd = EtcdOptions::new(vec![members[0].client_url.clone()]);
    etcd.prefix = "canary".into();
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // A opens first and leads (a library opened to serve waits for a leader).
    let mut a = Some(start(&replica(dir_a.path(), &etcd)).await.unwrap());
    let b = start(&replica(dir_b.path(), &etcd)).await.unwrap();
    let addr_a = a.as_ref().unwrap().addr;
    let (mut ca, mut cb) = (connect(addr_a).await, connect(b.addr).await);
    teach(&mut ca, "doors").await;
    ca.tasks
        .set_rollout(pb::SetRolloutRequest {
            task: "doors".into(),
            rollout: Some(pb::RolloutPolicy {
                mode: pb::RolloutMode::Canary as i32,
                canary_share: Some(0.5),
                min_episodes: Some(10),
                max_episodes: Some(60),
                margin: Some(0.05),
            }),
        })
        .await
        .unwrap();
    let mut live = 1;
    for round in 0..2 {
        let job = refit(&mut ca, "doors").await;
        let ended = ca.wait(&job.id).await.unwrap();
        assert_eq!(ended.state, pb::JobState::Succeeded as i32, "{ended:?}");
        let candidate = ended.controller_version;
        let t = get_task(&mut cb, "doors").await;
        assert_eq!(
            (t.controller_version, t.candidate_version),
            (live, candidate)
        );
        if round == 1 {
            // The leader goes; its lease lapses 10 s later and B's campaign wins.
            a.take().unwrap().stop().await.unwrap();
        }
        // Every report to B: the candidate always succeeds, the live version never does.
        for i in 0..12 {
            for (version, success) in [(candidate, true), (live, false)] {
                cb.acting
                    .report_episode(pb::ReportEpisodeRequest {
                        task: "doors".into(),
                        controller_version: version,
                        episode: Some(pb::EpisodeEnd {
                            episode_id: format!("r{round}-v{version}-{i}"),
                            success,
                            total_return: f64::from(u8::from(success)),
                            steps: 12,
                            ..Default::default()
                        }),
                    })
                    .await
                    .unwrap();
            }
        }
        let reported = Instant::now();
        loop {
            let t = get_task(&mut cb, "doors").await;
            if t.controller_version == candidate {
                println!(
                    "round {round}: promoted {:.1} s after the last report on the follower",
                    reported.elapsed().as_secs_f64()
                );
                break;
            }
            assert!(
                reported.elapsed() < Duration::from_secs(30),
                "round {round}: the candidate was never promoted: {t:?}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        live = candidate;
    }
    b.stop().await.unwrap();
}

async fn get_task(client: &mut Client, task: &str) -> pb::Task {
    client
        .tasks
        .get_task(pb::GetTaskRequest { name: task.into() })
        .await
        .unwrap()
        .into_inner()
}
