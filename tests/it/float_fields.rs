//! Issue 20's hostile suite, floats and sizes: every float field a client sends, on every
//! method that takes one, at +inf, -inf, NaN, +3e38 and -3e38, and repeated fields far over
//! their bounds. Each is refused INVALID_ARGUMENT naming its field; nothing is stored (the
//! task's demonstrations, skills, rollout and outcome counts are unchanged) and `firl admin
//! verify` is clean at the end.

use super::refusals::{box_step, minimal_task, refused, upload};
use super::service::{config, connect, put_skill};
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::{Running, start};
use tonic::Code;

const BAD_F32: [f32; 5] = [f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 3e38, -3e38];
const BAD_F64: [f64; 5] = [f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 3e38, -3e38];

async fn put(client: &mut Client, f: &dyn Fn(&mut pb::SkillManifest)) -> Result<(), tonic::Status> {
    let (mut manifest, bytes) = tiny_skill("probe", 7);
    f(&mut manifest);
    put_skill(client, manifest, &bytes).await.map(|_| ())
}

fn continuous(low: Vec<f32>, high: Vec<f32>) -> Option<pb::ActionSpec> {
    Some(pb::ActionSpec {
        kind: Some(pb::action_spec::Kind::Continuous(pb::ContinuousActions {
            low,
            high,
            ..Default::default()
        })),
    })
}

fn observation(f: &dyn Fn(&mut pb::Observation)) -> Option<pb::Observation> {
    let mut o = pb::Observation {
        observation: vec![0.1, 0.2, 0.3, 0.4],
        minimal: vec![1.0],
        features: Vec::new(),
    };
    f(&mut o);
    Some(o)
}

async fn act_stream(
    client: &mut Client,
    first: pb::ActStreamRequest,
    second: Option<pb::ActStreamRequest>,
) -> Result<(), tonic::Status> {
    let messages: Vec<_> = std::iter::once(first).chain(second).collect();
    let mut replies = client
        .acting
        .act_stream(tokio_stream::iter(messages))
        .await?
        .into_inner();
    while replies.message().await?.is_some() {}
    Ok(())
}

fn stream_step(task: &str, f: &dyn Fn(&mut pb::ActStreamRequest)) -> pb::ActStreamRequest {
    let mut m = pb::ActStreamRequest {
        task: task.into(),
        observation: observation(&|_| {}),
        episode_start: true,
        ..Default::default()
    };
    f(&mut m);
    m
}

fn episode_end(f: &dyn Fn(&mut pb::EpisodeEnd)) -> Option<pb::EpisodeEnd> {
    let mut e = pb::EpisodeEnd {
        episode_id: "e".into(),
        success: true,
        total_return: 1.0,
        steps: 3,
        executed_action: None,
        reward: None,
    };
    f(&mut e);
    Some(e)
}

/// Everything a refused call could have changed, to compare before and after.
async fn library_state(client: &mut Client) -> String {
    let skills = client
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner();
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest { name: "t".into() })
        .await
        .unwrap()
        .into_inner();
    let demos = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: "t".into() })
        .await
        .unwrap()
        .into_inner();
    let stats = client
        .tasks
        .get_task_stats(pb::GetTaskStatsRequest { task: "t".into() })
        .await
        .unwrap()
        .into_inner();
    format!("{skills:?}\n{task:?}\n{demos:?}\n{stats:?}")
}

/// A server with skill `s`, task `t` over it and a live controller fitted from one
/// demonstration.
pub(super) async fn fitted_task(dir: &std::path::Path) -> (Running, Client) {
    fitted_task_on(config(dir)).await
}

/// [`fitted_task`] on the library `cfg` names (sled or etcd).
pub(super) async fn fitted_task_on(mut cfg: firl::server::ServeConfig) -> (Running, Client) {
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(minimal_task("t", "s", None)),
        })
        .await
        .unwrap();
    // Action 0 is what skill `s` does on box_step's observation: the gate passes.
    let steps = (0..14)
        .map(|i| pb::DemoStep {
            action: 0,
            ..box_step(if i == 13 { 1.0 } else { 0.0 })
        })
        .collect();
    upload(&mut client, "t", Vec::new(), steps).await.unwrap();
    let job = client.fit("t").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    (server, client)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_float_field_at_inf_nan_and_3e38_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let before = library_state(&mut client).await;

    let mut refusals = 0;
    let mut check = |r: Result<(), tonic::Status>, field: &str, v: String| {
        let msg = refused(r, field);
        refusals += 1;
        if refusals % 5 == 1 {
            println!("{field} = {v}: {msg}");
        }
    };
    // A clamp bound below zero is refused too (0 declares none).
    for v in [-1.0f32, -1e-30] {
        let r = put(&mut client, &|m| m.observation.as_mut().unwrap().clip = v).await;
        check(r, "observation.clip", format!("{v:e}"));
    }
    for v in BAD_F32 {
        let shown = format!("{v:e}");
        // PutSkill: the observation's scale, offset and clip, a continuous action's bounds.
        let r = put(&mut client, &|m| {
            m.observation.as_mut().unwrap().scale = vec![1.0, v, 1.0, 1.0]
        })
        .await;
        check(r, "observation.scale[1]", shown.clone());
        let r = put(&mut client, &|m| {
            m.observation.as_mut().unwrap().offset = vec![v, 0.0, 0.0, 0.0]
        })
        .await;
        check(r, "observation.offset[0]", shown.clone());
        let r = put(&mut client, &|m| m.observation.as_mut().unwrap().clip = v).await;
        check(r, "observation.clip", shown.clone());
        let r = put(&mut client, &|m| m.action = continuous(vec![v], vec![1.0])).await;
        check(r, "low[0]", shown.clone());
        let r = put(&mut client, &|m| m.action = continuous(vec![-1.0], vec![v])).await;
        check(r, "high[0]", shown.clone());

        // CreateTask: epsilon.
        let fit = pb::FitConfig {
            action_epsilon: v,
            ..Default::default()
        };
        let r = client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(minimal_task("u", "s", Some(fit))),
            })
            .await
            .map(|_| ());
        check(r, "spec.fit.action_epsilon", shown.clone());

        // UploadDemonstration: every float of a step.
        let step = |f: &dyn Fn(&mut pb::DemoStep)| {
            let mut s = box_step(0.0);
            f(&mut s);
            vec![s; 3]
        };
        let names = || vec!["a".to_string()];
        for (field, named, steps) in [
            (
                "steps[0].observation[3]",
                false,
                step(&|s| s.observation[3] = v),
            ),
            ("steps[0].minimal[0]", false, step(&|s| s.minimal[0] = v)),
            (
                "steps[0].features[0]",
                true,
                step(&|s| s.features = vec![v]),
            ),
            ("steps[0].reward", false, step(&|s| s.reward = v)),
        ] {
            let feature_names = if named { names() } else { Vec::new() };
            let r = upload(&mut client, "t", feature_names, steps)
                .await
                .map(|_| ());
            check(r, field, shown.clone());
        }

        // Act and ActBatch: every float of an observation.
        for (field, obs) in [
            (
                "observation.observation[2]",
                observation(&|o| o.observation[2] = v),
            ),
            ("observation.minimal[0]", observation(&|o| o.minimal[0] = v)),
            (
                "observation.features[0]",
                observation(&|o| o.features = vec![v]),
            ),
        ] {
            let r = client
                .acting
                .act(pb::ActRequest {
                    task: "t".into(),
                    observation: obs.clone(),
                    ..Default::default()
                })
                .await
                .map(|_| ());
            check(r, field, shown.clone());
            let r = client
                .acting
                .act_batch(pb::ActBatchRequest {
                    task: "t".into(),
                    controller_version: 0,
                    observations: vec![observation(&|_| {}).unwrap(), obs.unwrap()],
                })
                .await
                .map(|_| ());
            check(
                r,
                &format!("observations[1].{}", &field[12..]),
                shown.clone(),
            );
        }

        // ActStream: an observation, the previous step's reward, an episode end's reward.
        let r = act_stream(
            &mut client,
            stream_step("t", &|m| m.observation = observation(&|o| o.minimal[0] = v)),
            None,
        )
        .await;
        check(r, "observation.minimal[0]", shown.clone());
        let second = stream_step("t", &|m| {
            m.episode_start = false;
            m.reward = Some(v)
        });
        let r = act_stream(&mut client, stream_step("t", &|_| {}), Some(second)).await;
        check(r, "reward", shown.clone());
        let end = stream_step("t", &|m| {
            m.episode_start = false;
            m.observation = None;
            m.episode_end = episode_end(&|e| {
                e.episode_id = String::new();
                e.reward = Some(v)
            });
        });
        let r = act_stream(&mut client, stream_step("t", &|_| {}), Some(end)).await;
        check(r, "episode_end.reward", shown.clone());
    }
    for v in BAD_F64 {
        let shown = format!("{v:e}");
        // CreateTask: the learning rate, the gate's thresholds, the rollout's share and margin.
        let gate = |f: &dyn Fn(&mut pb::QualityGate)| {
            let mut g = pb::QualityGate::default();
            f(&mut g);
            Some(pb::FitConfig {
                gate: Some(g),
                ..Default::default()
            })
        };
        let rollout = |f: &dyn Fn(&mut pb::RolloutPolicy)| {
            let mut p = pb::RolloutPolicy {
                mode: pb::RolloutMode::Canary as i32,
                ..Default::default()
            };
            f(&mut p);
            Some(p)
        };
        let lr = Some(pb::FitConfig {
            learning_rate: v,
            ..Default::default()
        });
        for (field, fit, policy) in [
            ("spec.fit.learning_rate", lr, None),
            (
                "spec.fit.gate.min_stage_evidence",
                gate(&|g| g.min_stage_evidence = Some(v)),
                None,
            ),
            (
                "spec.fit.gate.min_coverage",
                gate(&|g| g.min_coverage = Some(v)),
                None,
            ),
            (
                "spec.fit.gate.min_decisive_agreement",
                gate(&|g| g.min_decisive_agreement = Some(v)),
                None,
            ),
            (
                "spec.fit.gate.min_agreement",
                gate(&|g| g.min_agreement = Some(v)),
                None,
            ),
            ("canary_share", None, rollout(&|p| p.canary_share = Some(v))),
            ("margin", None, rollout(&|p| p.margin = Some(v))),
        ] {
            let mut spec = minimal_task("u", "s", fit);
            spec.rollout = policy;
            let r = client
                .tasks
                .create_task(pb::CreateTaskRequest { spec: Some(spec) })
                .await
                .map(|_| ());
            check(r, field, shown.clone());
            if policy.is_some() {
                let r = client
                    .tasks
                    .set_rollout(pb::SetRolloutRequest {
                        task: "t".into(),
                        rollout: policy,
                    })
                    .await
                    .map(|_| ());
                check(r, field, shown.clone());
            }
        }
        // ReportEpisode and ActStream's episode end: the total return.
        let r = client
            .acting
            .report_episode(pb::ReportEpisodeRequest {
                task: "t".into(),
                controller_version: 1,
                episode: episode_end(&|e| e.total_return = v),
            })
            .await
            .map(|_| ());
        check(r, "episode.total_return", shown.clone());
        let end = stream_step("t", &|m| {
            m.episode_start = false;
            m.observation = None;
            m.episode_end = episode_end(&|e| {
                e.episode_id = String::new();
                e.total_return = v
            });
        });
        let r = act_stream(&mut client, stream_step("t", &|_| {}), Some(end)).await;
        check(r, "episode_end.total_return", shown.clone());
    }
    println!("{refusals} refusals, each naming its field");
    assert_eq!(library_state(&mut client).await, before, "nothing changed");
    server.stop().await.unwrap();
    let (clean, report) = super::trust::verify(dir.path());
    assert!(clean, "{report}");
}

/// Repeated fields and strings far over their bounds, each well inside the 16 MiB message
/// limit (so only firl's own checks can refuse them): refused naming the field, nothing stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_repeated_fields_and_strings_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let before = library_state(&mut client).await;
    let long = "x".repeat(1 << 20);
    let mut shown = Vec::new();
    // A configured limit (pool size, steps, batch) answers RESOURCE_EXHAUSTED, a fixed bound
    // INVALID_ARGUMENT; either names the field.
    let mut check = |r: Result<(), tonic::Status>, field: &str| {
        let s = r.expect_err(field);
        assert!(
            matches!(s.code(), Code::InvalidArgument | Code::ResourceExhausted),
            "{field}: {s:?}"
        );
        assert!(
            s.message().contains(field),
            "{:?} should name {field}",
            s.message()
        );
        shown.push(format!("{field}: {:?} {}", s.code(), s.message()));
    };

    let r = put(&mut client, &|m| {
        m.labels = (0..10_000).map(|i| (format!("k{i}"), "v".into())).collect()
    })
    .await;
    check(r, "manifest.labels");
    let r = put(&mut client, &|m| {
        m.labels = [("k".to_string(), long.clone())].into_iter().collect()
    })
    .await;
    check(r, "manifest.labels");
    let r = put(&mut client, &|m| m.description = long.clone()).await;
    check(r, "manifest.description");
    let r = put(&mut client, &|m| {
        let mut shape = vec![4];
        shape.extend(std::iter::repeat_n(1, 100_000));
        m.observation.as_mut().unwrap().shape = shape;
    })
    .await;
    check(r, "manifest.observation.shape");
    let r = put(&mut client, &|m| {
        let mut sizes = vec![4];
        sizes.extend(std::iter::repeat_n(8, 100_000));
        sizes.push(2);
        m.network.as_mut().unwrap().sizes = sizes;
    })
    .await;
    check(r, "manifest.network.sizes");

    let refs = || {
        (0..100_000)
            .map(|_| pb::SkillRef {
                name: "s".into(),
                version: 0,
            })
            .collect::<Vec<_>>()
    };
    let mut spec = minimal_task("u", "s", None);
    spec.pool = refs();
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .map(|_| ());
    check(r, "spec.pool");
    let mut spec = minimal_task("u", "s", None);
    spec.description = long.clone();
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .map(|_| ());
    check(r, "spec.description");
    let r = client
        .tasks
        .update_pool(pb::UpdatePoolRequest {
            task: "t".into(),
            pool: refs(),
        })
        .await
        .map(|_| ());
    check(r, "pool");

    let names: Vec<String> = (0..100_000).map(|i| format!("f{i}")).collect();
    let r = upload(&mut client, "t", names, vec![box_step(0.0)])
        .await
        .map(|_| ());
    check(r, "header.feature_names: 100000 names");
    let upload_described = |description: String| {
        vec![pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: "t".into(),
                description,
                ..Default::default()
            }),
            steps: vec![box_step(0.0)],
        }]
    };
    let r = client
        .demos
        .upload_demonstration(tokio_stream::iter(upload_described(long.clone())))
        .await
        .map(|_| ());
    check(r, "header.description");
    let many_steps = vec![box_step(0.0); 200_000];
    let r = upload(&mut client, "t", Vec::new(), many_steps)
        .await
        .map(|_| ());
    check(r, "steps");

    let r = client
        .acting
        .act(pb::ActRequest {
            task: "t".into(),
            observation: observation(&|o| o.features = vec![0.5; 1_000_000]),
            ..Default::default()
        })
        .await
        .map(|_| ());
    check(r, "observation.features");
    let r = client
        .acting
        .act_batch(pb::ActBatchRequest {
            task: "t".into(),
            controller_version: 0,
            observations: vec![observation(&|_| {}).unwrap(); 100_000],
        })
        .await
        .map(|_| ());
    check(r, "observations");
    for line in &shown {
        println!("{}", &line[..line.len().min(200)]);
    }
    assert_eq!(library_state(&mut client).await, before, "nothing changed");
    server.stop().await.unwrap();
    let (clean, report) = super::trust::verify(dir.path());
    assert!(clean, "{report}");
}
