//! Commands that did not do what the docs say, through the binary against a real server:
//! `firl act` named MiniGrid actions for any skill, errors came in two formats and stayed
//! plain text under `--json`.

use super::float_fields::fitted_task;
use super::ops_cli::text;

use super::bin::output_async as firl;

fn args(list: &[&str], addr: &str) -> Vec<String> {
    let mut v: Vec<String> = list.iter().map(|s| s.to_string()).collect();
    v.extend(["--server".to_string(), addr.to_string()]);
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_names_only_minigrid_actions_and_errors_have_one_form() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let addr = server.addr.to_string();

    // A box skill's action is a number only (it printed "0 (left in MiniGrid)").
    let out = firl(args(
        &["act", "t", "[0.1, 0.2, 0.3, 0.4]", "--minimal", "1"],
        &addr,
    ))
    .await;
    let table = text(&out.stdout);
    assert!(out.status.success(), "{table}{}", text(&out.stderr));
    let action_row = table
        .lines()
        .find(|l| l.trim_start().starts_with("action"))
        .unwrap();
    assert_eq!(
        action_row.split_whitespace().collect::<Vec<_>>(),
        ["action:", "0"],
        "{table}"
    );

    // One error form: `error: what: CODE: message`, from operator commands and from
    // commands that pass a status up (quickstart); with --json one JSON object on stderr.
    let out = firl(args(&["task", "show", "nope"], &addr)).await;
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr.starts_with("error: ") && stderr.contains(": NOT_FOUND: "),
        "{stderr}"
    );
    let out = firl(args(
        &["quickstart", "--task-name", "bad name", "--episodes", "1"],
        &addr,
    ))
    .await;
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with("error: creating the task: INVALID_ARGUMENT: spec.name: "),
        "{stderr}"
    );
    assert!(!stderr.contains("Client specified"), "{stderr}");
    let out = firl(args(&["task", "show", "nope", "--json"], &addr)).await;
    let error: serde_json::Value = serde_json::from_str(text(&out.stderr).trim()).unwrap();
    assert_eq!(error["error"]["code"], "NOT_FOUND", "{error}");
    assert_eq!(error["error"]["exit_code"], 1);
    assert!(error["error"]["message"].as_str().unwrap().contains("nope"));
    assert!(out.stdout.is_empty());
    // `skill show` prints the normalisation and a box's bounds (only --json had them).
    let (mut manifest, bytes) = super::trust::tiny_skill("arm", 3);
    let observation = manifest.observation.as_mut().unwrap();
    (observation.scale, observation.offset) = (vec![2.0], vec![0.5, -0.5]);
    observation.clip = 5.0;
    manifest.action = Some(firl::api::v1::ActionSpec {
        kind: Some(firl::api::v1::action_spec::Kind::Continuous(
            firl::api::v1::ContinuousActions {
                low: vec![-1.0, 0.0],
                high: vec![1.0, 2.5],
                tanh_squash: false,
            },
        )),
    });
    super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap();
    let out = firl(args(&["skill", "show", "arm"], &addr)).await;
    let table = text(&out.stdout);
    assert!(
        table.contains("(x - [0.5, -0.5]) / [2] clamped to ±5"),
        "{table}"
    );
    assert!(
        table.contains("box 2: [-1, 1] [0, 2.5] (clipped)"),
        "{table}"
    );
    server.stop().await.unwrap();
}

/// A task's fit settings could not be changed after creation, and the refusal of a
/// zero-reward demonstration named losses that exist nowhere. Now it names the plain loss,
/// and `firl task set-fit` (SetFit) switches to it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_loss_is_named_and_set_fit_changes_it() {
    use firl::api::v1 as pb;
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let addr = server.addr.to_string();
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(super::refusals::minimal_task("z", "s", None)),
        })
        .await
        .unwrap();
    let steps = (0..14)
        .map(|_| pb::DemoStep {
            action: 0,
            ..super::refusals::box_step(0.0)
        })
        .collect();
    super::refusals::upload(&mut client, "z", Vec::new(), steps)
        .await
        .unwrap();
    let job = client.fit("z").await.unwrap();
    assert_eq!(job.state, pb::JobState::Failed as i32, "{job:?}");
    assert!(
        job.error.contains("LOSS_PLAIN") && job.error.contains("--loss plain"),
        "{}",
        job.error
    );
    let out = firl(args(
        &["task", "set-fit", "z", "--loss", "plain", "--json"],
        &addr,
    ))
    .await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let shown: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(shown["spec"]["fit"]["loss"], "plain", "{shown}");
    let job = client.fit("z").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    // Out of range is refused naming the field; the settings stay.
    let out = firl(args(
        &["task", "set-fit", "z", "--learning-rate", "2"],
        &addr,
    ))
    .await;
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("INVALID_ARGUMENT: fit.learning_rate: 2 is outside (0, 1]"),
        "{}",
        text(&out.stderr)
    );
    server.stop().await.unwrap();
}
