//! The buttons world through the real server: its six continuous press skills are uploaded,
//! a task is taught from one instructor demonstration, and held-out episodes are played
//! through one `ActStream` session by a real client, exactly like the grid skills.

use firl::api::v1 as pb;
use firl::client::Client;
use firl::env::Color;
use firl::learn::buttons::firl::load_pool;
use firl::policy::{Observation, Skill, SkillAction};
use firl::robot::TaskSpec;
use firl::server::{ServeConfig, start};
use std::path::PathBuf;
use tokio_stream::StreamExt;
use tonic::Code;

pub(super) fn pool_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("skills/robot")
}

pub(super) async fn put(client: &mut Client, skill: &Skill) -> pb::SkillVersion {
    let p = &skill.package;
    let bytes = firl::policy::skill::weights_to_safetensors(&p.weights);
    let firl::policy::ActionSpec::Continuous { low, high, .. } = &p.meta.action else {
        panic!("buttons-world skills act continuously")
    };
    let manifest = pb::SkillManifest {
        name: p.meta.name.clone(),
        description: p.meta.description.clone(),
        labels: [("world".to_string(), "buttons".to_string())].into(),
        observation: Some(pb::ObservationSpec {
            kind: "box".into(),
            shape: vec![firl::robot::OBS_LEN as u32],
            scale: Vec::new(),
            offset: Vec::new(),
            clip: 0.0,
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Continuous(pb::ContinuousActions {
                low: low.clone(),
                high: high.clone(),
                tanh_squash: false,
            })),
        }),
        network: Some(pb::NetworkConfig {
            sizes: p.network.sizes.iter().map(|&s| s as u32).collect(),
            activation: "tanh".into(),
        }),
        weights_format: pb::WeightsFormat::FirlSafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&bytes),
        breaking_change: false,
    };
    super::service::put_skill(client, manifest, &bytes)
        .await
        .unwrap()
}

pub(super) async fn upload(
    client: &mut Client,
    task: &str,
    steps: Vec<pb::DemoStep>,
) -> Result<pb::Demonstration, tonic::Status> {
    client
        .demos
        .upload_demonstration(tokio_stream::iter(vec![pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: task.into(),
                feature_names: Vec::new(),
                description: "buttons-world instructor".into(),
                ..Default::default()
            }),
            steps,
        }]))
        .await
        .map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn buttons_world_is_taught_from_one_demo_and_played_through_act_stream() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.path().to_path_buf(),
        seed_builtin_skills: false,
        ..ServeConfig::default()
    })
    .await
    .unwrap();
    let mut client = Client::connect(&format!("http://{}", server.addr))
        .await
        .unwrap();
    let skills = load_pool(&pool_dir()).unwrap();
    let mut pool = Vec::new();
    for skill in &skills {
        let v = put(&mut client, skill).await;
        pool.push(pb::SkillRef {
            name: v.name,
            version: v.version,
        });
    }
    let spec = pb::TaskSpec {
        name: "rgb".into(),
        description: "press red, green, blue".into(),
        pool,
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        // ε and the indicator left to the service (its automatic rule).
        fit: Some(pb::FitConfig {
            loss: pb::Loss::ReturnToGo as i32,
            ..Default::default()
        }),
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    };
    // An indicator the proto does not define is refused, naming the field, and no task is
    // stored.
    let mut unknown = spec.clone();
    unknown.fit.as_mut().unwrap().action_match = 9;
    let err = client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(unknown),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument, "{err:?}");
    assert!(err.message().contains("spec.fit.action_match"), "{err:?}");
    let spec_proto = spec.clone();
    let task = client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .unwrap()
        .into_inner();
    let fit = task.spec.unwrap().fit.unwrap();
    assert_eq!(fit.action_match, pb::ActionMatch::Unspecified as i32);
    assert_eq!(fit.action_epsilon, 0.0);
    // The one recorder and the one upload: `firl demo record --world buttons` writes the
    // buttons world's file (with the grid world's task flags), `firl demo upload` takes it.
    let file = dir.path().join("buttons-demos.json");
    let cli = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
            .args(args)
            .output()
            .unwrap()
    };
    let out = cli(&[
        "demo",
        "record",
        "--world",
        "buttons",
        "--order",
        "red,green,blue",
        "--episodes",
        "2",
        "--seed",
        "1000",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recorded = firl::demo::DemoFile::<firl::world::Buttons>::load(&file).unwrap();
    assert_eq!(recorded.demonstrations.len(), 2);
    let addr = server.addr.to_string();
    let out = tokio::task::spawn_blocking({
        let file = file.clone();
        move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
                .args([
                    "demo",
                    "upload",
                    "rgb",
                    file.to_str().unwrap(),
                    "--index",
                    "1",
                ])
                .args(["--server", &addr, "--json"])
                .output()
                .unwrap()
        }
    })
    .await
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let uploaded: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        uploaded[0]["steps"].as_u64(),
        Some(recorded.demonstrations[1].steps.len() as u64)
    );
    // A grid flag is refused for the buttons world, naming it.
    let out = cli(&[
        "demo", "record", "--world", "buttons", "--size", "7", "--out", "x.json",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--size"));
    client
        .demos
        .delete_demonstration(pb::DeleteDemonstrationRequest {
            task: "rgb".into(),
            id: uploaded[0]["id"].as_u64().unwrap(),
        })
        .await
        .unwrap();

    let spec = TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
    let demo = firl::demo::record::<firl::world::Buttons>(&spec, 1, 1_000)
        .unwrap()
        .demonstrations
        .remove(0);
    let steps: Vec<pb::DemoStep> = demo
        .steps
        .iter()
        .map(firl::server::convert::pb_demo_step)
        .collect();

    // Actions that do not fit the skills' box, or a discrete action, are refused naming the
    // field, and nothing is stored.
    let mut outside = steps.clone();
    outside[3].continuous_action[1] = 1.5;
    let err = upload(&mut client, "rgb", outside).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message()
            .starts_with("steps[3].continuous_action[1]: 1.5 is outside [-1, 1]"),
        "{err:?}"
    );
    let mut discrete = steps.clone();
    discrete[0].continuous_action.clear();
    let err = upload(&mut client, "rgb", discrete).await.unwrap_err();
    assert!(
        err.message().starts_with("steps[0].continuous_action"),
        "{err:?}"
    );
    let mut short = steps.clone();
    short[2].observation.pop();
    let err = upload(&mut client, "rgb", short).await.unwrap_err();
    assert!(
        err.message()
            .starts_with("steps[2].observation: 33 values, the pool's skills read 34"),
        "{err:?}"
    );
    let listed = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: "rgb".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(listed.demonstrations.is_empty());

    // Steps that disagree with each other about what the controller reads are refused too.
    let mut ragged = steps.clone();
    ragged[5].minimal.pop();
    let err = upload(&mut client, "rgb", ragged).await.unwrap_err();
    assert!(
        err.message()
            .starts_with("steps[5].minimal: 2 values, but steps[0] has 3"),
        "{err:?}"
    );
    let mut named = steps.clone();
    named[1].features.push(0.0);
    let err = client
        .demos
        .upload_demonstration(tokio_stream::iter(vec![pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: "rgb".into(),
                feature_names: firl::robot::FEATURE_NAMES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
                description: String::new(),
                ..Default::default()
            }),
            steps: named,
        }]))
        .await
        .unwrap_err();
    assert!(
        err.message().starts_with(&format!(
            "steps[1].features: {} values, expected {} (one per header.feature_names)",
            firl::robot::FEATURE_NAMES.len() + 1,
            firl::robot::FEATURE_NAMES.len()
        )),
        "{err:?}"
    );

    upload(&mut client, "rgb", steps.clone()).await.unwrap();
    // A later demonstration must send the minimal observation the stored ones do.
    let mut shorter = steps.clone();
    shorter.iter_mut().for_each(|s| {
        s.minimal.pop();
    });
    let err = upload(&mut client, "rgb", shorter).await.unwrap_err();
    assert!(
        err.message()
            .starts_with("steps[0].minimal: 2 values, but the task's stored demonstrations send 3"),
        "{err:?}"
    );
    let job = client.fit("rgb").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{}", job.error);
    let report = job.report.expect("the job carries its fit report");
    assert!(report.gate.as_ref().unwrap().passed, "{report:?}");
    assert_eq!(report.indicator, "graded");
    assert!(
        report.epsilon_rule.starts_with("automatic") && report.epsilon > 0.0,
        "{report:?}"
    );

    // The old default (threshold, ε 0.1) matches almost no step of this demonstrator: the
    // gate refuses the fit, saying to change ε, and stores no controller.
    let mut tight = spec_proto.clone();
    tight.name = "rgb-tight".into();
    tight.fit = Some(pb::FitConfig {
        loss: pb::Loss::ReturnToGo as i32,
        action_epsilon: 0.1,
        action_match: pb::ActionMatch::Threshold as i32,
        ..Default::default()
    });
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(tight) })
        .await
        .unwrap();
    upload(&mut client, "rgb-tight", steps.clone())
        .await
        .unwrap();
    let refused = client.fit("rgb-tight").await.unwrap();
    assert_eq!(refused.state, pb::JobState::Failed as i32, "{refused:?}");
    assert!(
        refused.error.contains("quality gate") && refused.error.contains("action_epsilon"),
        "{}",
        refused.error
    );
    let gate = refused.report.unwrap().gate.unwrap();
    assert!(!gate.passed && !gate.forced, "{gate:?}");
    let tight_task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "rgb-tight".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(tight_task.controller_version, 0);

    // Held-out episodes through one ActStream session; every reply is the chosen skill's own
    // action on the observation, as the library computes it.
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::ActStreamRequest>(1);
    let mut replies = client
        .acting
        .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let episodes = 30;
    let mut successes = 0;
    let mut chosen = std::collections::BTreeSet::new();
    for e in 0..episodes {
        let mut ep = spec.generate(3_500_000_000 + e);
        let mut first = true;
        while !ep.is_done() {
            let obs = ep.observe();
            tx.send(pb::ActStreamRequest {
                task: if first { "rgb".into() } else { String::new() },
                observation: Some(pb::Observation {
                    observation: obs.clone(),
                    minimal: ep.minimal_obs(),
                    features: Vec::new(),
                }),
                episode_start: first,
                ..Default::default()
            })
            .await
            .unwrap();
            first = false;
            let reply = replies.next().await.unwrap().unwrap();
            let name = reply.skill.unwrap().name;
            let skill = skills.iter().find(|s| s.name() == name).unwrap();
            let own = skill.act(&[&Observation::Vector(obs)]).remove(0);
            assert_eq!(
                own,
                SkillAction::Continuous(reply.continuous_action.clone())
            );
            chosen.insert(name);
            ep.step(&reply.continuous_action);
        }
        successes += ep.is_success() as usize;
    }
    drop(tx);
    assert!(
        successes >= 24,
        "{successes}/{episodes} episodes succeeded through ActStream"
    );
    assert!(
        ["press-red", "press-green", "press-blue"]
            .iter()
            .all(|n| chosen.contains(*n)),
        "{chosen:?}"
    );
    server.stop().await.unwrap();
}
