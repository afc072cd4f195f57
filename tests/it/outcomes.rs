//! Issue 19 part 4 (outcomes): what clients report of their episodes is counted per
//! controller version exactly once per episode id, through retries (sequential and
//! concurrent), both reporting paths (ReportEpisode and ActStream's episode_end) and a
//! restart; bad reports are refused naming the field and change nothing.

use super::etcd::{Backend, Place};
use super::ops::{http_get, samples, teach};
use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::client::{Client, observation};
use firl::env::{Color, TaskSpec};
use firl::server::start;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use tonic::Code;

/// One episode as its client saw it.
#[derive(Clone, Debug)]
struct Truth {
    success: bool,
    total_return: f64,
    steps: u32,
}

fn end(id: &str, t: &Truth) -> pb::EpisodeEnd {
    pb::EpisodeEnd {
        episode_id: id.into(),
        success: t.success,
        total_return: t.total_return,
        steps: t.steps,
        ..Default::default()
    }
}

fn report(id: &str, t: &Truth) -> pb::ReportEpisodeRequest {
    pb::ReportEpisodeRequest {
        task: "doors".into(),
        controller_version: 1,
        episode: Some(end(id, t)),
    }
}

/// Reports through ActStream: one real step of an episode, then its end.
async fn stream_report(client: &mut Client, id: &str, t: &Truth, seed: u64) -> bool {
    let ep = TaskSpec::open_doors(vec![Color::Red, Color::Blue]).generate(seed);
    let messages = vec![
        pb::ActStreamRequest {
            task: "doors".into(),
            observation: Some(observation(&ep)),
            episode_start: true,
            episode_id: id.into(),
            ..Default::default()
        },
        pb::ActStreamRequest {
            episode_end: Some(end("", t)),
            ..Default::default()
        },
    ];
    let mut replies = client
        .acting
        .act_stream(tokio_stream::iter(messages))
        .await
        .unwrap()
        .into_inner();
    let step = replies.message().await.unwrap().unwrap();
    assert_eq!(step.controller_version, 1);
    let ended = replies.message().await.unwrap().unwrap();
    assert_eq!(ended.controller_version, 1);
    ended.episode_recorded
}

async fn stats(client: &mut Client) -> pb::EpisodeStats {
    let reply = client
        .tasks
        .get_task_stats(pb::GetTaskStatsRequest {
            task: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.versions.len(), 1);
    assert_eq!(reply.versions[0].role, "live");
    reply.versions[0].stats.unwrap()
}

fn assert_counts_equal(s: &pb::EpisodeStats, truth: &BTreeMap<String, Truth>) {
    let n = truth.len() as u64;
    let successes = truth.values().filter(|t| t.success).count() as u64;
    let returns: f64 = truth.values().map(|t| t.total_return).sum();
    let steps: u64 = truth.values().map(|t| u64::from(t.steps)).sum();
    assert_eq!((s.episodes, s.successes), (n, successes), "{s:?}");
    assert!(
        (s.mean_return * n as f64 - returns).abs() < 1e-6 * returns.abs().max(1.0),
        "mean return {} × {n} vs {returns}",
        s.mean_return
    );
    assert!(
        (s.mean_steps * n as f64 - steps as f64).abs() < 1e-6,
        "mean steps {} × {n} vs {steps}",
        s.mean_steps
    );
    let (lo, hi) = firl::service::outcomes::wilson(successes, n, firl::service::outcomes::Z95);
    assert!((s.success_low - lo).abs() < 1e-12 && (s.success_high - hi).abs() < 1e-12);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn counts_equal_the_clients_own_over_1200_episodes_with_retries_and_a_restart_on_sled() {
    counts_equal_the_clients_own(Backend::Sled).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn counts_equal_the_clients_own_over_1200_episodes_with_retries_and_a_restart_on_etcd() {
    counts_equal_the_clients_own(Backend::Etcd).await;
}

async fn counts_equal_the_clients_own(backend: Backend) {
    let place = Place::new(backend);
    let mut cfg = place.serve_config();
    cfg.metrics_listen = Some("127.0.0.1:0".parse().unwrap());
    let mut server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    teach(&mut client, "doors").await;

    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let mut truth: BTreeMap<String, Truth> = BTreeMap::new();
    let (mut retries, mut concurrent, mut streamed) = (0, 0, 0);
    for k in 0..1200u64 {
        if k == 600 {
            // A restart: what was acknowledged is on disk, and ids reported before it are
            // still known afterwards.
            server.stop().await.unwrap();
            server = start(&cfg).await.unwrap();
            client = connect(server.addr).await;
            assert_counts_equal(&stats(&mut client).await, &truth);
        }
        let id = format!("client-7.episode-{k}");
        let t = Truth {
            success: rng.random_bool(0.7),
            total_return: (rng.random_range(-1.0..3.0f64) * 1000.0).round() / 1000.0,
            steps: rng.random_range(1..=300),
        };
        truth.insert(id.clone(), t.clone());
        match k % 5 {
            // The same report sent twice at once over two connections: counted once.
            0 => {
                let mut other = connect(server.addr).await;
                let (a, b) = tokio::join!(
                    client.acting.report_episode(report(&id, &t)),
                    other.acting.report_episode(report(&id, &t))
                );
                let (a, b) = (a.unwrap().into_inner(), b.unwrap().into_inner());
                assert!(
                    a.recorded ^ b.recorded,
                    "exactly one of two concurrent reports counts"
                );
                concurrent += 1;
            }
            1 => {
                assert!(stream_report(&mut client, &id, &t, k).await);
                streamed += 1;
            }
            _ => {
                let r = client.acting.report_episode(report(&id, &t)).await.unwrap();
                assert!(r.into_inner().recorded);
            }
        }
        // Retries of earlier episodes (before the restart too), by either path.
        if rng.random_bool(0.3) {
            let j = rng.random_range(0..=k);
            let old_id = format!("client-7.episode-{j}");
            let old = truth[&old_id].clone();
            let recorded = if rng.random_bool(0.5) {
                client
                    .acting
                    .report_episode(report(&old_id, &old))
                    .await
                    .unwrap()
                    .into_inner()
                    .recorded
            } else {
                stream_report(&mut client, &old_id, &old, j).await
            };
            assert!(!recorded, "a retry of {old_id} was counted again");
            retries += 1;
        }
    }
    let s = stats(&mut client).await;
    assert_counts_equal(&s, &truth);
    println!(
        "{} episodes ({streamed} through ActStream, {concurrent} sent twice at once), {retries} retries: server {}/{} successes, mean return {:.4}, mean steps {:.2}",
        truth.len(),
        s.successes,
        s.episodes,
        s.mean_return,
        s.mean_steps
    );
    let controller = client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: "doors".into(),
            version: 0,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(controller.role, "live");
    assert_eq!(controller.outcomes.unwrap(), s);

    let (_, text) = http_get(server.metrics_addr.unwrap(), "/metrics").await;
    let m = samples(&text);
    let label = r#"{role="live",task="doors",version="1"}"#;
    assert_eq!(
        m[&format!("firl_controller_episodes{label}")],
        s.episodes as f64
    );
    assert_eq!(
        m[&format!("firl_controller_successes{label}")],
        s.successes as f64
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_reports_are_refused_naming_the_field_and_count_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    teach(&mut client, "doors").await;
    let good = Truth {
        success: true,
        total_return: 2.0,
        steps: 40,
    };
    let with = |f: &dyn Fn(&mut pb::ReportEpisodeRequest)| {
        let mut r = report("episode-1", &good);
        f(&mut r);
        r
    };
    let cases: Vec<(pb::ReportEpisodeRequest, Code, &str)> = vec![
        (with(&|r| r.task = "nope".into()), Code::NotFound, "nope"),
        (
            with(&|r| r.task = "../x".into()),
            Code::InvalidArgument,
            "task",
        ),
        (
            with(&|r| r.controller_version = 0),
            Code::InvalidArgument,
            "controller_version",
        ),
        (
            with(&|r| r.controller_version = 9),
            Code::NotFound,
            "controller_version",
        ),
        (
            with(&|r| r.episode = None),
            Code::InvalidArgument,
            "episode: required",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().episode_id = String::new()),
            Code::InvalidArgument,
            "episode.episode_id",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().episode_id = "a/b".into()),
            Code::InvalidArgument,
            "episode.episode_id",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().total_return = f64::NAN),
            Code::InvalidArgument,
            "episode.total_return",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().total_return = f64::INFINITY),
            Code::InvalidArgument,
            "episode.total_return",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().total_return = 1e13),
            Code::InvalidArgument,
            "episode.total_return",
        ),
        (
            with(&|r| r.episode.as_mut().unwrap().steps = 0),
            Code::InvalidArgument,
            "episode.steps",
        ),
    ];
    for (request, code, field) in cases {
        let e = client
            .acting
            .report_episode(request.clone())
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "{request:?}: {e:?}");
        assert!(
            e.message().contains(field),
            "{field} not in {:?}",
            e.message()
        );
    }

    // ActStream: an end with no episode open, with an observation, twice, or with another id.
    let ep = TaskSpec::open_doors(vec![Color::Red, Color::Blue]).generate(3);
    let step = |id: &str| pb::ActStreamRequest {
        task: "doors".into(),
        observation: Some(observation(&ep)),
        episode_start: true,
        episode_id: id.into(),
        ..Default::default()
    };
    let end_msg = |id: &str, t: &Truth| pb::ActStreamRequest {
        episode_end: Some(end(id, t)),
        ..Default::default()
    };
    let stream_cases: Vec<(Vec<pb::ActStreamRequest>, &str)> = vec![
        (
            vec![end_msg("e-2", &good)],
            "episode_end: no episode is open",
        ),
        (
            vec![step("e-3"), {
                let mut m = end_msg("", &good);
                m.observation = Some(observation(&ep));
                m
            }],
            "observation: an episode_end message carries no observation",
        ),
        (
            vec![step("e-4"), end_msg("", &good), end_msg("", &good)],
            "episode_end: no episode is open",
        ),
        (
            vec![step("e-5"), end_msg("e-6", &good)],
            "episode_end.episode_id",
        ),
        (
            vec![
                step("e-7"),
                end_msg(
                    "",
                    &Truth {
                        steps: 0,
                        ..good.clone()
                    },
                ),
            ],
            "episode_end.steps",
        ),
        (
            vec![
                step("e-8"),
                pb::ActStreamRequest {
                    observation: Some(observation(&ep)),
                    episode_id: "e-9".into(),
                    ..Default::default()
                },
            ],
            "episode_id",
        ),
    ];
    for (messages, field) in stream_cases {
        let mut replies = client
            .acting
            .act_stream(tokio_stream::iter(messages.clone()))
            .await
            .unwrap()
            .into_inner();
        let error = loop {
            match replies.message().await {
                Ok(Some(_)) => continue,
                Ok(None) => panic!("{messages:?} was not refused"),
                Err(e) => break e,
            }
        };
        assert_eq!(error.code(), Code::InvalidArgument, "{error:?}");
        assert!(
            error.message().contains(field),
            "{field} not in {:?}",
            error.message()
        );
    }
    // Only e-4's first end was counted.
    let s = stats(&mut client).await;
    assert_eq!(
        (s.episodes, s.successes, s.mean_steps),
        (1, 1, 40.0),
        "{s:?}"
    );

    // Rollout policies out of range, at creation and later.
    let bad_policies: Vec<(pb::RolloutPolicy, &str)> = vec![
        (
            pb::RolloutPolicy {
                mode: 7,
                ..Default::default()
            },
            "mode",
        ),
        (
            pb::RolloutPolicy {
                canary_share: Some(0.0),
                ..Default::default()
            },
            "canary_share",
        ),
        (
            pb::RolloutPolicy {
                canary_share: Some(f64::NAN),
                ..Default::default()
            },
            "canary_share",
        ),
        (
            pb::RolloutPolicy {
                min_episodes: Some(0),
                ..Default::default()
            },
            "min_episodes",
        ),
        (
            pb::RolloutPolicy {
                min_episodes: Some(50),
                max_episodes: Some(20),
                ..Default::default()
            },
            "max_episodes",
        ),
        (
            pb::RolloutPolicy {
                margin: Some(0.9),
                ..Default::default()
            },
            "margin",
        ),
    ];
    for (policy, field) in bad_policies {
        let e = client
            .tasks
            .set_rollout(pb::SetRolloutRequest {
                task: "doors".into(),
                rollout: Some(policy),
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains(&format!("rollout.{field}")), "{e:?}");
        let e = client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(pb::TaskSpec {
                    rollout: Some(policy),
                    ..super::service::paper_task_spec("other")
                }),
            })
            .await
            .unwrap_err();
        assert!(
            e.message().contains(&format!("spec.rollout.{field}")),
            "{e:?}"
        );
    }
    let e = client
        .tasks
        .set_rollout(pb::SetRolloutRequest {
            task: "doors".into(),
            rollout: None,
        })
        .await
        .unwrap_err();
    assert!(e.message().starts_with("rollout: required"), "{e:?}");
    // Nothing of that was stored.
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        task.spec.unwrap().rollout.unwrap().mode,
        pb::RolloutMode::Immediate as i32
    );
    assert!(
        client
            .tasks
            .get_task(pb::GetTaskRequest {
                name: "other".into()
            })
            .await
            .is_err()
    );
    // Promotion and rollback with nothing to act on name what is missing.
    let e = client
        .tasks
        .promote_controller(pb::PromoteControllerRequest {
            task: "doors".into(),
            version: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("no candidate"), "{e:?}");
    let e = client
        .tasks
        .rollback_controller(pb::RollbackControllerRequest {
            task: "doors".into(),
            to_version: 5,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{e:?}");
    assert!(e.message().starts_with("to_version"), "{e:?}");
    server.stop().await.unwrap();
}
