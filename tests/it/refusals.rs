//! Issue 20 ("Trust, second round"): inputs that used to be stored or to reach a fit are
//! refused naming their field, and nothing is stored (through the real server and client).

use super::service::{config, connect, put_skill};
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::{Running, start};
use tonic::Code;

async fn server(dir: &std::path::Path) -> (Running, Client) {
    let mut cfg = config(dir);
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let client = connect(server.addr).await;
    (server, client)
}

pub(super) fn refused<T: std::fmt::Debug>(r: Result<T, tonic::Status>, field: &str) -> String {
    let s = r.expect_err(field);
    assert_eq!(s.code(), Code::InvalidArgument, "{field}: {s:?}");
    assert!(
        s.message().contains(field),
        "{:?} should name {field}",
        s.message()
    );
    s.message().to_string()
}

pub(super) fn minimal_task(name: &str, skill: &str, fit: Option<pb::FitConfig>) -> pb::TaskSpec {
    pb::TaskSpec {
        name: name.into(),
        description: String::new(),
        pool: vec![pb::SkillRef {
            name: skill.into(),
            version: 0,
        }],
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit,
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    }
}

async fn task_count(client: &mut Client) -> usize {
    client
        .tasks
        .list_tasks(pb::ListTasksRequest::default())
        .await
        .unwrap()
        .into_inner()
        .tasks
        .len()
}

/// Item 6 and 11: a controller's depth, width and weight count, the learning rate, the epoch
/// count and epsilon have documented ranges; `hidden = [64] * 10000` or a learning rate of
/// 1e38 used to be accepted and fitted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fit_settings_outside_their_ranges_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path()).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    let fit = |f: &dyn Fn(&mut pb::FitConfig)| {
        let mut c = pb::FitConfig::default();
        f(&mut c);
        Some(c)
    };
    let cases: Vec<(&str, Option<pb::FitConfig>)> = vec![
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![64; 10_000])),
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![4096; 64])),
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![4096, 4096])),
        ("spec.fit.hidden[1]", fit(&|c| c.hidden = vec![8, 0])),
        ("spec.fit.hidden[0]", fit(&|c| c.hidden = vec![5000])),
        ("spec.fit.learning_rate", fit(&|c| c.learning_rate = 1e38)),
        ("spec.fit.learning_rate", fit(&|c| c.learning_rate = -0.1)),
        (
            "spec.fit.learning_rate",
            fit(&|c| c.learning_rate = f64::NAN),
        ),
        ("spec.fit.max_epochs", fit(&|c| c.max_epochs = 1_000_000)),
        (
            "spec.fit.action_epsilon",
            fit(&|c| c.action_epsilon = f32::INFINITY),
        ),
        ("spec.fit.action_epsilon", fit(&|c| c.action_epsilon = 3e38)),
    ];
    for (i, (field, fit)) in cases.into_iter().enumerate() {
        let spec = minimal_task(&format!("t{i}"), "s", fit);
        let msg = refused(
            client
                .tasks
                .create_task(pb::CreateTaskRequest { spec: Some(spec) })
                .await,
            field,
        );
        println!("{field}: {msg}");
    }
    assert_eq!(task_count(&mut client).await, 0);
    // The edges are accepted.
    let edge = fit(&|c| {
        c.hidden = vec![2048, 2048];
        c.learning_rate = 1.0;
        c.max_epochs = 100_000;
    });
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(minimal_task("edge", "s", edge)),
        })
        .await
        .unwrap();
    server.stop().await.unwrap();
}

pub(super) async fn upload(
    client: &mut Client,
    task: &str,
    feature_names: Vec<String>,
    steps: Vec<pb::DemoStep>,
) -> Result<pb::Demonstration, tonic::Status> {
    let upload = vec![pb::UploadDemonstrationRequest {
        header: Some(pb::DemoHeader {
            task: task.into(),
            feature_names,
            ..Default::default()
        }),
        steps,
    }];
    client
        .demos
        .upload_demonstration(tokio_stream::iter(upload))
        .await
        .map(|r| r.into_inner())
}

pub(super) fn box_step(reward: f32) -> pb::DemoStep {
    pb::DemoStep {
        observation: vec![0.1, 0.2, 0.3, 0.4],
        minimal: vec![1.0],
        features: Vec::new(),
        action: 1,
        continuous_action: Vec::new(),
        reward,
    }
}

/// Items 4 and 8: 14 steps of reward -3e38 summed to -inf, stored as `null`, and made the task
/// unreadable (ListDemonstrations, StartFit, uploads and backup failed); a million features
/// were stored on a task that reads none. Each is refused naming its field; unnamed features
/// the task does not read are not stored; the task stays readable and holds the good
/// demonstrations only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demonstration_values_outside_their_ranges_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path()).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(minimal_task("t", "s", None)),
        })
        .await
        .unwrap();
    let with = |f: &dyn Fn(&mut pb::DemoStep)| {
        let mut s = box_step(0.0);
        f(&mut s);
        (0..14).map(|_| s.clone()).collect::<Vec<_>>()
    };
    let none = Vec::new;
    let cases: Vec<(&str, Vec<String>, Vec<pb::DemoStep>)> = vec![
        ("steps[0].reward", none(), with(&|s| s.reward = -3e38)),
        ("steps[0].reward", none(), with(&|s| s.reward = f32::NAN)),
        ("steps[0].reward", none(), with(&|s| s.reward = 2e6)),
        (
            "steps[0].observation[2]",
            none(),
            with(&|s| s.observation[2] = 3e38),
        ),
        (
            "steps[0].observation[0]",
            none(),
            with(&|s| s.observation[0] = f32::NEG_INFINITY),
        ),
        (
            "steps[0].minimal[0]",
            none(),
            with(&|s| s.minimal[0] = -3e38),
        ),
        (
            "steps[0].minimal",
            none(),
            with(&|s| s.minimal = vec![0.0; 5000]),
        ),
        (
            "steps[0].features",
            none(),
            with(&|s| s.features = vec![0.5; 1_000_000])[..1].to_vec(),
        ),
        (
            "steps[0].features",
            vec!["a".into(), "b".into()],
            with(&|s| s.features = vec![0.5; 3]),
        ),
        (
            "steps[0].features[1]",
            vec!["a".into(), "b".into()],
            with(&|s| s.features = vec![0.5, f32::INFINITY]),
        ),
    ];
    for (field, names, steps) in cases {
        let msg = refused(upload(&mut client, "t", names, steps).await, field);
        println!("{field}: {msg}");
    }
    // The bounds themselves are accepted, and named features are kept.
    let edge = with(&|s| {
        s.reward = -1e6;
        s.observation[0] = 1e9;
        s.features = vec![0.5, -1e9];
    });
    let demo = upload(&mut client, "t", vec!["a".into(), "b".into()], edge)
        .await
        .unwrap();
    assert_eq!(demo.total_reward, -14e6);
    let unnamed = with(&|s| s.features = vec![0.5; 3]);
    upload(&mut client, "t", Vec::new(), unnamed).await.unwrap();
    let lib = server.lib.clone();
    let stored: Vec<usize> = lib
        .demos("t")
        .unwrap()
        .iter()
        .map(|d| lib.demo_steps(d).unwrap()[0].features.len())
        .collect();
    assert_eq!(stored, [2, 0], "named features kept, unnamed ones dropped");
    drop(lib);
    let listed = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: "t".into() })
        .await
        .unwrap()
        .into_inner()
        .demonstrations;
    assert_eq!(listed.len(), 2);
    server.stop().await.unwrap();
    let (clean, report) = super::trust::verify(dir.path());
    assert!(clean, "{report}");
}

/// Item 6: a fit whose memory estimate is above `max_fit_memory_bytes` ends FAILED saying so
/// before it starts (a [4096]*64 controller reached 968 MB at epoch 0), and a normal fit
/// queued behind it then runs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_above_the_memory_limit_fails_before_it_starts() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    cfg.limits.max_fit_memory_bytes = 16 << 20;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    let big = pb::FitConfig {
        hidden: vec![2048, 2048],
        ..Default::default()
    };
    for (task, fit) in [("big", Some(big)), ("small", None)] {
        client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(minimal_task(task, "s", fit)),
            })
            .await
            .unwrap();
        let steps = (0..14)
            .map(|i| box_step(if i == 13 { 1.0 } else { 0.0 }))
            .collect();
        upload(&mut client, task, Vec::new(), steps).await.unwrap();
    }
    let big = client.fit("big").await.unwrap();
    println!("big: {:?}: {}", big.state, big.error);
    assert_eq!(big.state, pb::JobState::Failed as i32);
    assert!(big.error.contains("max_fit_memory_bytes"), "{}", big.error);
    let small = client.fit("small").await.unwrap();
    assert_ne!(small.state, pb::JobState::Running as i32, "{small:?}");
    assert!(
        small.error.is_empty() || !small.error.contains("max_fit"),
        "{small:?}"
    );
    server.stop().await.unwrap();
}

/// Item 6: one fit cannot starve the queue. With one fit worker, a fit that would run for
/// minutes ends FAILED at `max_fit_seconds` naming it, and a cancelled one ends CANCELLED at
/// once; the normal fit queued behind each then succeeds (it stayed RUNNING for over 60 s).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_fit_ends_at_its_time_limit_or_cancel_and_the_queue_moves_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    cfg.fit_workers = 1;
    cfg.limits.max_fit_seconds = 1;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    let slow = pb::FitConfig {
        hidden: vec![1024, 1024],
        max_epochs: 100_000,
        ..Default::default()
    };
    // The slow task's 2,000 steps share one input, alternate the demonstrated action and are
    // all rewarded, so its loss has a floor (0.25) far above the target; it could end only at a
    // plateau, 50 epochs of ~2,000 x 1024 x 1024 on from its start (far past the time limit on
    // any machine), so only the time limit (or a cancel) ends it. With one rewarded step, the
    // target was reached in two epochs and the test raced the limit.
    for (task, fit, steps) in [("slow", Some(slow), 2000), ("small", None, 14)] {
        client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(minimal_task(task, "s", fit)),
            })
            .await
            .unwrap();
        let steps = (0..steps)
            .map(|i| pb::DemoStep {
                action: if steps > 14 { i % 2 } else { 0 },
                ..box_step(if steps > 14 || i == steps - 1 {
                    1.0
                } else {
                    0.0
                })
            })
            .collect();
        upload(&mut client, task, Vec::new(), steps).await.unwrap();
    }
    let start_fit = |task: &str| pb::StartFitRequest {
        task: task.into(),
        force: false,
    };
    for cancel in [false, true] {
        let started = std::time::Instant::now();
        let slow = client.fits.start_fit(start_fit("slow")).await.unwrap();
        let small = client.fits.start_fit(start_fit("small")).await.unwrap();
        let (slow, small) = (slow.into_inner().id, small.into_inner().id);
        if cancel {
            tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            client
                .fits
                .cancel_job(pb::CancelJobRequest { id: slow.clone() })
                .await
                .unwrap();
        }
        let slow = client.wait(&slow).await.unwrap();
        let small = client.wait(&small).await.unwrap();
        println!(
            "cancel {cancel}: slow fit {:?} ({}), small fit {:?}, both done after {:?}",
            pb::JobState::try_from(slow.state).unwrap(),
            slow.error,
            pb::JobState::try_from(small.state).unwrap(),
            started.elapsed()
        );
        if cancel {
            assert_eq!(slow.state, pb::JobState::Cancelled as i32, "{slow:?}");
        } else {
            assert_eq!(slow.state, pb::JobState::Failed as i32, "{slow:?}");
            assert!(
                slow.error.contains("max_fit_seconds (1 s)"),
                "{}",
                slow.error
            );
        }
        assert_eq!(small.state, pb::JobState::Succeeded as i32, "{small:?}");
    }
    server.stop().await.unwrap();
}
