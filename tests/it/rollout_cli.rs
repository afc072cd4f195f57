//! The rollout commands of the operator CLI (`firl task stats|promote|rollback|rollout|
//! report-episode`, `task create --rollout`, `act --episode-id`): the real binary against an
//! in-process server, as docs/service.md "Outcomes and rollout" shows them.

use super::ops_cli::{Live, path, record, text};
use firl::env::Color;

#[test]
fn rollout_commands_route_report_promote_and_roll_back() {
    let live = Live::start();
    let tmp = tempfile::tempdir().unwrap();
    let created = live.json(&[
        "task",
        "create",
        "doors",
        "--rollout",
        "canary",
        "--canary-share",
        "0.5",
        "--min-episodes",
        "10",
    ]);
    let rollout = &created["spec"]["rollout"];
    assert_eq!(rollout["mode"], "canary");
    assert_eq!(
        (
            rollout["canary_share"].as_f64(),
            rollout["min_episodes"].as_u64(),
            rollout["max_episodes"].as_u64(),
        ),
        (Some(0.5), Some(10), Some(1000))
    );
    let demos = record(
        tmp.path(),
        "demo.json",
        vec![Color::Red, Color::Blue],
        1,
        2_000_000_000,
    );
    live.ok(&["demo", "upload", "doors", path(&demos)]);
    live.ok(&["fit", "start", "doors", "--watch"]);
    live.ok(&["fit", "start", "doors", "--watch"]);
    let task = live.json(&["task", "show", "doors"]);
    assert_eq!(
        (
            task["controller_version"].as_u64(),
            task["candidate_version"].as_u64()
        ),
        (Some(1), Some(2))
    );
    assert_eq!(task["decisions"][0]["kind"], "candidate");
    assert_eq!(task["controller"]["role"], "live");

    // As in docs/service.md: ep-1 falls in the candidate's half, ep-3 in the live one's, and an
    // episode without an id gets the live version.
    let file: firl::demo::DemoFile = firl::demo::DemoFile::load(&demos).unwrap();
    let step = firl::server::convert::pb_demo_step(&file.demonstrations[0].steps[0]);
    let step_file = tmp.path().join("step.json");
    std::fs::write(
        &step_file,
        serde_json::json!({"observation": step.observation, "minimal": step.minimal}).to_string(),
    )
    .unwrap();
    let acted = live.json(&["act", "doors", path(&step_file), "--episode-id", "ep-1"]);
    assert_eq!(acted["controller_version"], 2);
    let acted = live.json(&["act", "doors", path(&step_file), "--episode-id", "ep-3"]);
    assert_eq!(acted["controller_version"], 1);
    assert_eq!(
        live.json(&["act", "doors", path(&step_file)])["controller_version"],
        1
    );
    let report = [
        "task",
        "report-episode",
        "doors",
        "--controller-version",
        "2",
        "--episode-id",
        "ep-1",
        "--success",
        "--total-return",
        "2",
        "--steps",
        "12",
    ];
    let first = live.json(&report);
    assert_eq!(
        (
            first["recorded"].as_bool(),
            first["stats"]["episodes"].as_u64()
        ),
        (Some(true), Some(1))
    );
    assert!(
        live.ok(&report)
            .contains("no: this episode id was counted already")
    );
    let stats = live.json(&["task", "stats", "doors"]);
    assert_eq!(stats[1]["role"], "candidate");
    assert_eq!(stats[1]["stats"]["successes"], 1);
    let table = live.ok(&["task", "stats", "doors"]);
    assert!(
        table.contains("candidate") && table.contains("100.0%"),
        "{table}"
    );

    // Refused reports name the field; a rollout command without a mode is a usage error.
    let mut bad = report.to_vec();
    let last = bad.len() - 1;
    bad[last] = "0";
    let out = live.run(&bad);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("episode.steps"),
        "{}",
        text(&out.stderr)
    );
    assert_eq!(
        live.run(&["task", "rollout", "doors"]).status.code(),
        Some(2)
    );

    // The operator promotes, rolls back and changes the policy.
    assert_eq!(
        live.json(&["task", "promote", "doors"])["controller_version"],
        2
    );
    let back = live.json(&["task", "rollback", "doors", "--to", "1"]);
    assert_eq!(back["controller_version"], 1);
    assert_eq!(back["rejected_versions"], serde_json::json!([2]));
    let canary = live.json(&[
        "task",
        "rollout",
        "doors",
        "--rollout",
        "canary",
        "--max-episodes",
        "50",
        "--margin",
        "0.1",
    ]);
    let rollout = &canary["spec"]["rollout"];
    assert_eq!(
        (
            rollout["max_episodes"].as_u64(),
            rollout["margin"].as_f64(),
            rollout["canary_share"].as_f64()
        ),
        (Some(50), Some(0.1), Some(0.1))
    );
    let shadow = live.json(&["task", "rollout", "doors", "--rollout", "shadow"]);
    assert_eq!(shadow["spec"]["rollout"]["mode"], "shadow");
    let shown = live.ok(&["task", "show", "doors"]);
    assert!(
        shown.contains("rolled_back controller 2 by operator"),
        "{shown}"
    );
    assert!(
        shown.contains("rejected:") && shown.contains("rollout:      shadow"),
        "{shown}"
    );
}
