//! `Acting.ActSkill` and `firl skill act`: one skill as a policy, with no task, acting as it
//! does inside a task (the same decoding and normalisation).

use super::float_fields::fitted_task;
use firl::api::v1 as pb;
use tonic::Code;

fn obs(values: Vec<f32>) -> pb::Observation {
    pb::Observation {
        observation: values,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_skill_acts_alone_as_it_does_in_a_task() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let inputs = [
        vec![0.1, 0.2, 0.3, 0.4],
        vec![-0.9, 0.5, 0.0, 0.7],
        vec![0.8, -0.8, 0.3, -0.1],
    ];
    let reply = client
        .acting
        .act_skill(pb::ActSkillRequest {
            skill: "s".into(),
            version: 0,
            observations: inputs.iter().cloned().map(obs).collect(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        reply.skill.as_ref().map(|s| (s.name.as_str(), s.version)),
        Some(("s", 1))
    );
    assert_eq!(reply.actions.len(), 3);
    // Task "t" has only skill s in its pool: its Act answers are s's actions.
    for (values, got) in inputs.iter().zip(&reply.actions) {
        let act = client
            .acting
            .act(pb::ActRequest {
                task: "t".into(),
                observation: Some(pb::Observation {
                    minimal: vec![1.0],
                    ..obs(values.clone())
                }),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(act.action, got.action, "{values:?}");
    }
    // Bad input names the field; an unknown skill is NOT_FOUND.
    let bad = client
        .acting
        .act_skill(pb::ActSkillRequest {
            skill: "s".into(),
            version: 0,
            observations: vec![obs(vec![0.0; 4]), obs(vec![0.0; 5])],
        })
        .await
        .unwrap_err();
    assert_eq!(bad.code(), Code::InvalidArgument);
    assert!(
        bad.message().starts_with("observations[1].observation"),
        "{bad:?}"
    );
    let missing = client
        .acting
        .act_skill(pb::ActSkillRequest {
            skill: "nope".into(),
            version: 0,
            observations: vec![obs(vec![0.0; 4])],
        })
        .await
        .unwrap_err();
    assert_eq!(missing.code(), Code::NotFound, "{missing:?}");

    // The CLI: one observation or a batch, --json.
    let addr = server.addr.to_string();
    let out = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
            .args([
                "skill",
                "act",
                "s",
                "[[0.1, 0.2, 0.3, 0.4], [-0.9, 0.5, 0.0, 0.7]]",
            ])
            .args(["--json", "--server", &addr])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shown: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(shown["skill"]["name"], "s");
    assert_eq!(shown["actions"][0]["action"], reply.actions[0].action);
    assert_eq!(shown["actions"][1]["action"], reply.actions[1].action);
    server.stop().await.unwrap();
}
