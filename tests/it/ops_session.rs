//! The docs/operator-cli.md session through the real `firl` binary, and the commands that
//! read skills from disk working outside the repository (pools built into firl by default).

use super::ops_cli::{Live, firl_in, package_dir, path, record, text};
use firl::env::Color;
use serde_json::Value;

#[test]
fn commands_that_read_skills_default_to_builtin_pools_outside_the_repository() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = record(
        tmp.path(),
        "demos.json",
        vec![Color::Red, Color::Blue],
        1,
        2_000_000_000,
    );
    let out = firl_in(Some(tmp.path()), &["fit", "--demos", "demos.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("fit: "), "{}", text(&out.stdout));
    let out = firl_in(
        Some(tmp.path()),
        &["eval-pool", "--order", "red,blue", "--episodes", "20"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("success"),
        "{}",
        text(&out.stdout)
    );
    let out = firl_in(
        Some(tmp.path()),
        &["fit", "--demos", path(&demos), "--skills", "skills"],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("`--skills memoryless`"),
        "{}",
        text(&out.stderr)
    );

    // reproduce's three default pools are built in too (a tiny run: 1 seed, 5 episodes, short
    // baselines).
    let args = [
        "reproduce",
        "--quick",
        "--seeds",
        "1",
        "--episodes",
        "5",
        "--max-demos",
        "1",
        "--ppo-steps",
        "2048",
        "--apex-steps",
        "2048",
        "--out",
        "results",
    ];
    let out = firl_in(Some(tmp.path()), &args);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let results = std::fs::read_to_string(tmp.path().join("results/results.md")).unwrap();
    let wanted = r#""skills":"unseen-cells","compare_skills":["door-memory","memoryless"]"#;
    assert!(results.contains(wanted), "{results}");
}

/// The docs/operator-cli.md session: a skill trained with `firl train-skill` goes into the
/// running server with one command, and the task that follows it (auto_refit) is refitted and
/// serves the new version without a restart.
#[test]
fn a_trained_skill_goes_live_and_the_task_following_it_is_refitted() {
    let live = Live::start();
    let tmp = tempfile::tempdir().unwrap();
    live.json(&["task", "create", "doors", "--auto-refit"]);
    let demos = record(
        tmp.path(),
        "demo.json",
        vec![Color::Red, Color::Blue, Color::Yellow],
        1,
        2_000_000_000,
    );
    live.json(&["demo", "upload", "doors", path(&demos)]);
    let (code, updates, stderr) = live.json_lines(&["fit", "start", "doors", "--watch"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(updates.last().unwrap()["controller_version"], 1);

    // A short, gentle continuation of the built-in red skill (one PPO update at a small learning
    // rate), as docs/operator-cli.md runs it.
    let red = package_dir(tmp.path(), "red-v1", 0);
    let red_v2 = tmp.path().join("red-v2");
    let out = firl_in(
        None,
        &[
            "train-skill",
            "--color",
            "red",
            "--init",
            path(&red),
            "--out",
            path(&red_v2),
            "--steps",
            "4096",
            "--eval-every",
            "4096",
            "--val-episodes",
            "20",
            "--eval-episodes",
            "50",
            "--seed",
            "1",
            "--lr",
            "1e-5",
            "--door-memory",
            "--unseen-cells",
            "--quiet",
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));

    let put = live.json(&["skill", "put", path(&red_v2)]);
    assert_eq!(
        (put["name"].as_str(), put["version"].as_u64()),
        (Some("open-red"), Some(2))
    );
    let jobs = live.json(&["fit", "list", "--task", "doors"]);
    let refit = jobs
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["trigger"] == "auto-refit")
        .expect("the put queued an auto refit");
    let (code, updates, stderr) = live.json_lines(&["fit", "watch", refit["id"].as_str().unwrap()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(updates.last().unwrap()["controller_version"], 2);
    let task = live.json(&["task", "show", "doors"]);
    assert_eq!(task["controller_version"], 2);
    assert!(
        task["controller"]["skills"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!({"name": "open-red", "version": 2}))
    );

    // The first step of the demonstration (a firl-demos step) is the red stage: the new skill acts.
    let step = tmp.path().join("step.json");
    let file: Value = serde_json::from_slice(&std::fs::read(&demos).unwrap()).unwrap();
    std::fs::write(&step, file["demonstrations"][0]["steps"][0].to_string()).unwrap();
    let acted = live.json(&["act", "doors", path(&step)]);
    assert_eq!(
        acted["skill"],
        serde_json::json!({"name": "open-red", "version": 2})
    );
    assert_eq!(acted["controller_version"], 2);
}
