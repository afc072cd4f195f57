//! Issue 19 part 6 (corrections become demonstrations). A box world with two classes of
//! episode: the class is the minimal observation, and an episode succeeds when every one of
//! its 4 steps takes the class's action (+1 a step; a wrong action ends it). The one uploaded
//! demonstration shows class 0 only, so the fitted controller picks push-left everywhere and
//! fails every class-1 episode. A person takes over in two class-1 episodes (ActStream's
//! `executed_action`), both succeed, and the session keeps each as a correction
//! demonstration; the refit of a task that learns from corrections then wins on class 1
//! (and still on class 0), while a task that does not keeps failing there.

use super::service::{config, connect, put_skill, safetensors_of};
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::start;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

const STEPS: usize = 4;

/// A box skill (4 values in, 2 actions) that always answers `action`.
fn constant_skill(name: &str, action: usize) -> (pb::SkillManifest, Vec<u8>) {
    let zeros = |n: usize| vec![0f32; n];
    let (w0, b0, w1) = (zeros(32), zeros(8), zeros(16));
    let b1: Vec<f32> = if action == 0 {
        vec![1.0, -1.0]
    } else {
        vec![-1.0, 1.0]
    };
    let bytes = safetensors_of(vec![
        ("0.weight".into(), vec![8, 4], &w0),
        ("0.bias".into(), vec![8], &b0),
        ("2.weight".into(), vec![2, 8], &w1),
        ("2.bias".into(), vec![2], &b1),
    ]);
    let manifest = pb::SkillManifest {
        name: name.into(),
        description: format!("always action {action}"),
        observation: Some(pb::ObservationSpec {
            kind: "box".into(),
            shape: vec![4],
            ..Default::default()
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
                n: 2,
            })),
        }),
        network: Some(pb::NetworkConfig {
            sizes: vec![4, 8, 2],
            activation: "tanh".into(),
        }),
        weights_format: pb::WeightsFormat::TorchSequentialSafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&bytes),
        ..Default::default()
    };
    (manifest, bytes)
}

fn observation(rng: &mut ChaCha8Rng, class: u32) -> pb::Observation {
    pb::Observation {
        observation: (0..4).map(|_| rng.random_range(-1.0..1.0f32)).collect(),
        minimal: vec![class as f32],
        features: Vec::new(),
    }
}

async fn create(client: &mut Client, name: &str, learn_from_corrections: bool) {
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(pb::TaskSpec {
                name: name.into(),
                pool: ["push-left", "push-right"]
                    .iter()
                    .map(|n| pb::SkillRef {
                        name: n.to_string(),
                        version: 0,
                    })
                    .collect(),
                observation: Some(pb::ObservationSelection {
                    kind: Some(pb::observation_selection::Kind::Minimal(true)),
                }),
                fit: Some(pb::FitConfig {
                    seed: 3,
                    ..Default::default()
                }),
                learn_from_corrections,
                ..Default::default()
            }),
        })
        .await
        .unwrap();
    // One demonstration of class 0: push-left, +1 a step.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let steps = (0..STEPS)
        .map(|_| {
            let o = observation(&mut rng, 0);
            pb::DemoStep {
                observation: o.observation,
                minimal: o.minimal,
                action: 0,
                reward: 1.0,
                ..Default::default()
            }
        })
        .collect();
    client
        .demos
        .upload_demonstration(tokio_stream::iter([
            pb::UploadDemonstrationRequest {
                header: Some(pb::DemoHeader {
                    task: name.into(),
                    description: "class 0".into(),
                    ..Default::default()
                }),
                steps: Vec::new(),
            },
            pb::UploadDemonstrationRequest {
                header: None,
                steps,
            },
        ]))
        .await
        .unwrap();
    let job = client.fit(name).await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
}

/// How one episode went: (success, the episode_end reply). `person`: the action a person
/// takes over with at every step (None: the agent's).
async fn episode(
    client: &mut Client,
    task: &str,
    class: u32,
    seed: u64,
    person: Option<u32>,
) -> (bool, pb::ActResponse) {
    let (tx, rx) = mpsc::channel(1);
    let mut replies = client
        .acting
        .act_stream(ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut executed, mut reward, mut total) = (None, None, 0.0);
    let mut steps = 0;
    let mut success = false;
    for k in 0..STEPS {
        tx.send(pb::ActStreamRequest {
            task: task.into(),
            observation: Some(observation(&mut rng, class)),
            episode_start: k == 0,
            episode_id: if k == 0 {
                format!("{task}-{seed}")
            } else {
                String::new()
            },
            executed_action: executed,
            reward,
            ..Default::default()
        })
        .await
        .unwrap();
        let reply = replies.message().await.unwrap().unwrap();
        let action = person.unwrap_or(reply.action);
        executed = (action != reply.action).then_some(action);
        steps += 1;
        let r = if action == class { 1.0 } else { 0.0 };
        reward = Some(r);
        total += f64::from(r);
        if action != class {
            break;
        }
        success = k + 1 == STEPS;
    }
    tx.send(pb::ActStreamRequest {
        episode_end: Some(pb::EpisodeEnd {
            success,
            total_return: total,
            steps,
            executed_action: executed,
            reward,
            ..Default::default()
        }),
        ..Default::default()
    })
    .await
    .unwrap();
    let end = replies.message().await.unwrap().unwrap();
    (success, end)
}

async fn successes(
    client: &mut Client,
    task: &str,
    class: u32,
    seeds: std::ops::Range<u64>,
) -> usize {
    let mut ok = 0;
    for seed in seeds {
        ok += episode(client, task, class, seed, None).await.0 as usize;
    }
    ok
}

async fn corrections(client: &mut Client, task: &str) -> Vec<pb::Demonstration> {
    client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: task.into() })
        .await
        .unwrap()
        .into_inner()
        .demonstrations
        .into_iter()
        .filter(|d| d.correction)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_takeovers_correct_a_failing_class_and_the_refit_wins_there() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    for (name, action) in [("push-left", 0), ("push-right", 1)] {
        let (m, bytes) = constant_skill(name, action);
        put_skill(&mut client, m, &bytes).await.unwrap();
    }
    create(&mut client, "sides", true).await;
    create(&mut client, "sides-off", false).await;
    for task in ["sides", "sides-off"] {
        assert_eq!(
            successes(&mut client, task, 0, 100..120).await,
            20,
            "{task} class 0"
        );
        assert_eq!(
            successes(&mut client, task, 1, 100..120).await,
            0,
            "{task} class 1"
        );
    }

    // Episodes that keep nothing: a takeover that fails, and a success without one.
    let (ok, end) = episode(&mut client, "sides", 0, 7, Some(1)).await;
    assert!(!ok && end.correction_demo_id == 0);
    let (ok, end) = episode(&mut client, "sides", 0, 8, None).await;
    assert!(ok && end.correction_demo_id == 0);
    assert!(corrections(&mut client, "sides").await.is_empty());

    // Two takeovers on class 1, on each task.
    for task in ["sides", "sides-off"] {
        for seed in [1, 2] {
            let (ok, end) = episode(&mut client, task, 1, seed, Some(1)).await;
            assert!(ok && end.episode_recorded, "{end:?}");
            assert!(end.correction_demo_id > 0, "{end:?}");
        }
        let kept = corrections(&mut client, task).await;
        assert_eq!(kept.len(), 2);
        assert!(
            kept.iter()
                .all(|d| d.steps as usize == STEPS && d.total_reward == STEPS as f32)
        );
        assert!(
            kept[0].description.starts_with("correction: episode"),
            "{:?}",
            kept[0]
        );
    }

    // The refits: the task that learns from corrections wins on class 1 and keeps class 0;
    // the other fits on its one demonstration and still fails there.
    for task in ["sides", "sides-off"] {
        let job = client.fit(task).await.unwrap();
        assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
        assert_eq!(job.controller_version, 2);
    }
    let (on1, on0) = (
        successes(&mut client, "sides", 1, 200..240).await,
        successes(&mut client, "sides", 0, 200..240).await,
    );
    let off1 = successes(&mut client, "sides-off", 1, 200..240).await;
    println!(
        "after two corrections: class 1 {on1}/40, class 0 {on0}/40; without learning from them: class 1 {off1}/40"
    );
    assert_eq!((on1, on0, off1), (40, 40, 0));

    // Corrections are deleted like any demonstration.
    let first = corrections(&mut client, "sides").await.remove(0);
    client
        .demos
        .delete_demonstration(pb::DeleteDemonstrationRequest {
            task: "sides".into(),
            id: first.id,
        })
        .await
        .unwrap();
    assert_eq!(corrections(&mut client, "sides").await.len(), 1);

    // A non-finite reward is refused naming the field.
    let e = client
        .acting
        .act_stream(tokio_stream::iter([pb::ActStreamRequest {
            task: "sides".into(),
            observation: Some(observation(&mut ChaCha8Rng::seed_from_u64(3), 1)),
            reward: Some(f32::NAN),
            ..Default::default()
        }]))
        .await
        .unwrap()
        .into_inner()
        .message()
        .await
        .unwrap_err();
    assert!(e.message().starts_with("reward:"), "{e:?}");
    server.stop().await.unwrap();
}

/// `firl teach`'s take-over (`o` during a replay) sends the episode through ActStream as a
/// person taking over does: here the agent of a task fitted on the wrong door order acts,
/// and the person's actions are the instructor's for the right order, so the server keeps
/// the steps from the first one that differs as a correction.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_teach_takeover_sends_a_correction_from_the_first_step_that_differs() {
    use firl::env::{Color, TaskSpec};
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(pb::TaskSpec {
                auto_refit: false,
                ..super::service::paper_task_spec("doors")
            }),
        })
        .await
        .unwrap();
    let wrong = TaskSpec::open_doors(vec![Color::Blue, Color::Red]);
    let demo = firl::demo::record_with_instructor(&wrong, 1, 5)
        .demonstrations
        .remove(0);
    client.upload_demo("doors", &demo, 16).await.unwrap();
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "doors".into(),
            force: true,
        })
        .await
        .unwrap()
        .into_inner();
    client.wait(&job.id).await.unwrap();

    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let seed = 4_100_000_000;
    let plan = firl::env::instructor::plan_within_limit(&spec.generate(seed)).unwrap();
    let remote = firl::teach::remote::Remote {
        connect: firl::client::Connect::new(format!("http://{}", server.addr)),
        task: "doors".into(),
        create_task: false,
    };
    let (tx, rx) = std::sync::mpsc::channel();
    remote
        .correct(tx, spec.clone(), seed, plan.clone())
        .await
        .unwrap();
    let status = match rx.recv().unwrap() {
        firl::teach::remote::Report::Status(s) => s,
        _ => panic!("a status line"),
    };
    assert!(
        status.starts_with(&format!(
            "Your correction of episode {seed} is demonstration"
        )),
        "{status}"
    );
    let kept = corrections(&mut client, "doors").await;
    assert_eq!(kept.len(), 1);
    // The agent's first action that the person did not take starts the correction.
    let agent_frames = firl::render::play::grid_agent(&mut client, "doors", spec.generate(seed))
        .await
        .unwrap();
    let agent: Vec<&str> = agent_frames[1..]
        .iter()
        .map(|f| f.note.as_ref().unwrap().action.as_str())
        .collect();
    let first = plan
        .iter()
        .zip(&agent)
        .position(|(p, a)| p.name() != *a)
        .expect("the wrong-order agent leaves the plan");
    assert_eq!(kept[0].steps as usize, plan.len() - first, "{:?}", kept[0]);
    assert_eq!(kept[0].total_reward, 2.0);
    server.stop().await.unwrap();
}
