//! Fit jobs always end: a fit that cannot run ends FAILED with its reason, its watchers are
//! released, cancelling a finished job changes nothing, and a restart does not run it again.
//! A running fit is cancelled to CANCELLED, and CancelJob answers with that final state.

use super::service::{config, connect};
use super::shutdown::slow_task;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::env::{Color, TaskSpec};
use firl::records::DemoRecord;
use firl::server::start;
use firl::store::Store;
use std::time::Duration;

fn feature_task(name: &str) -> pb::TaskSpec {
    pb::TaskSpec {
        name: name.into(),
        description: String::new(),
        pool: firl::client::builtin_pool(),
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Features(
                pb::FeatureNames {
                    names: vec!["agent_x".into(), "agent_y".into(), "door_open.red".into()],
                },
            )),
        }),
        fit: None,
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    }
}

/// Follows a job's watch stream to its end; a stream that does not end within a minute is a
/// hang (the defect this file guards against), not a slow machine.
async fn watch_to_end(client: &mut Client, id: &str) -> Vec<pb::Job> {
    let mut stream = client
        .fits
        .watch_job(pb::GetJobRequest { id: id.into() })
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    let ended = tokio::time::timeout(Duration::from_secs(60), async {
        while let Some(j) = stream.message().await.unwrap() {
            seen.push(j);
        }
    })
    .await;
    assert!(ended.is_ok(), "WatchJob did not end: {seen:?}");
    seen
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_that_cannot_run_ends_failed_releases_watchers_and_is_not_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red]);
    {
        let server = start(&config(dir.path())).await.unwrap();
        let mut client = connect(server.addr).await;
        client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(feature_task("feat")),
            })
            .await
            .unwrap();
        let demo = firl::demo::record_with_instructor(&spec, 1, 3)
            .demonstrations
            .remove(0);
        // The report's upload: a header naming one feature, steps with four values, against
        // a task reading three named features. Refused, naming the field; nothing stored.
        let mut steps: Vec<pb::DemoStep> = demo.steps[..4]
            .iter()
            .map(firl::server::convert::pb_demo_step)
            .collect();
        for s in &mut steps {
            s.features = vec![1.0, 2.0, 3.0, 4.0];
        }
        let messages = vec![
            pb::UploadDemonstrationRequest {
                header: Some(pb::DemoHeader {
                    task: "feat".into(),
                    feature_names: vec!["agent_x".into()],
                    description: String::new(),
                    ..Default::default()
                }),
                steps: Vec::new(),
            },
            pb::UploadDemonstrationRequest {
                header: None,
                steps,
            },
        ];
        let err = client
            .demos
            .upload_demonstration(tokio_stream::iter(messages))
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::InvalidArgument, "{err:?}");
        assert!(err.message().contains("header.feature_names"), "{err:?}");
        client.upload_demo("feat", &demo, 8).await.unwrap();
        let listed = client
            .demos
            .list_demonstrations(pb::ListDemonstrationsRequest {
                task: "feat".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            listed.demonstrations.len(),
            1,
            "only the valid one is stored"
        );
        server.stop().await.unwrap();
    }
    // A stored demonstration whose steps carry one feature value where the task reads three
    // named features (what the upload check now refuses, written here behind its back, as a
    // record from an older version or a bad migration could be).
    {
        let store = Store::open(dir.path()).unwrap();
        let mut records: Vec<DemoRecord> = store.demos("feat").unwrap();
        let mut d = records.remove(0);
        let mut steps = store.demo_steps(&d).unwrap();
        for s in &mut steps {
            s.features.truncate(1);
        }
        (d.steps, d.steps_blob) = (Some(steps), None);
        store.put_demo(&d).unwrap();
        store.flush_blocking().unwrap();
    }

    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "feat".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    let seen = watch_to_end(&mut client, &job.id).await;
    let last = seen.last().expect("at least the job itself");
    assert_eq!(last.state, pb::JobState::Failed as i32, "{seen:?}");
    assert!(
        last.error.contains("steps[0].features") && last.error.contains("agent_x"),
        "{}",
        last.error
    );
    // Watching a finished job ends at once with its final state.
    let again = watch_to_end(&mut client, &job.id).await;
    assert_eq!(again.len(), 1);
    assert_eq!(again[0].state, pb::JobState::Failed as i32);
    // Cancelling it changes nothing.
    let cancelled = client
        .fits
        .cancel_job(pb::CancelJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(cancelled.state, pb::JobState::Failed as i32);
    server.stop().await.unwrap();

    // A restart does not run it again.
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let stored = client
        .fits
        .get_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(stored.state, pb::JobState::Failed as i32, "{stored:?}");
    assert_eq!(stored.error, last.error);
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "feat".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, 0, "no controller was stored");
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_running_fit_answers_cancelled() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    // A fit of seconds, and early stopping waits 50 epochs at least; the cancel comes as
    // soon as it runs.
    slow_task(&mut client).await;
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "slow".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    // Wait until it runs (a watch update past the queued state).
    let mut stream = client
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    while let Some(j) = stream.message().await.unwrap() {
        if j.state != pb::JobState::Queued as i32 {
            break;
        }
    }
    let cancelled = client
        .fits
        .cancel_job(pb::CancelJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    // The reply waits for the fit to stop at its next epoch.
    assert_eq!(
        cancelled.state,
        pb::JobState::Cancelled as i32,
        "{cancelled:?}"
    );
    assert!(cancelled.finished.is_some());
    let seen = watch_to_end(&mut client, &job.id).await;
    assert_eq!(seen.last().unwrap().state, pb::JobState::Cancelled as i32);
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "slow".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        task.controller_version, 0,
        "a cancelled fit stores no controller"
    );
    server.stop().await.unwrap();
}

/// GetJob and ListJobs showed epoch 0 and loss 0 for the whole of a running fit while
/// WatchJob streamed its progress: they now show the running fit's latest epoch and loss.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn get_job_shows_a_running_fits_progress() {
    use super::refusals::{box_step, minimal_task, upload};
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = super::service::config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = firl::server::start(&cfg).await.unwrap();
    let mut client = super::service::connect(server.addr).await;
    let (manifest, bytes) = super::trust::tiny_skill("s", 1);
    super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap();
    // Alternating actions on one input under the plain loss (every step weighs 1): a loss
    // floor, so the fit runs until the plateau rule, and is cancelled before.
    let fit = pb::FitConfig {
        loss: pb::Loss::Plain as i32,
        max_epochs: 100_000,
        ..Default::default()
    };
    let mut spec = minimal_task("long", "s", Some(fit));
    spec.fit.as_mut().unwrap().hidden = vec![256, 256];
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .unwrap();
    let steps = (0..2000)
        .map(|i| pb::DemoStep {
            action: if i == 1999 { 0 } else { i % 2 },
            ..box_step(if i == 1999 { 1.0 } else { 0.0 })
        })
        .collect();
    upload(&mut client, "long", Vec::new(), steps)
        .await
        .unwrap();
    let id = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "long".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner()
        .id;
    let started = std::time::Instant::now();
    let mut seen = None;
    while started.elapsed() < std::time::Duration::from_secs(20) {
        let job = client
            .fits
            .get_job(pb::GetJobRequest { id: id.clone() })
            .await
            .unwrap()
            .into_inner();
        if job.state == pb::JobState::Running as i32 && job.epoch > 0 {
            seen = Some((job.epoch, job.loss));
            break;
        }
        assert!(job.state != pb::JobState::Failed as i32, "{job:?}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    let (epoch, loss) = seen.expect("GetJob shows the running fit's epoch");
    assert!(loss > 0.0, "epoch {epoch}, loss {loss}");
    let listed = client
        .fits
        .list_jobs(pb::ListJobsRequest {
            task: "long".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(listed.jobs[0].epoch >= epoch, "{listed:?}");
    client
        .fits
        .cancel_job(pb::CancelJobRequest { id: id.clone() })
        .await
        .unwrap();
    let end = client.wait(&id).await.unwrap();
    assert_eq!(end.state, pb::JobState::Cancelled as i32, "{end:?}");
    server.stop().await.unwrap();
}
