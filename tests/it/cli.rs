//! The `firl` binary's documented outputs: replay lines, demo files, stats.

use firl::demo::DemoFile;
use firl::env::{Action, Episode, Layout};
use std::process::Command;

pub(super) use super::bin::{fails as firl_fails, succeeds as firl};

pub(super) const LAYOUT: &str = r#"{"size": 9, "see_through_walls": false, "agent": {"pos": [2, 3], "dir": 0},
  "doors": [{"pos": [4, 3], "color": "red", "state": "closed"}, {"pos": [6, 6], "color": "blue", "state": "closed"}],
  "objects": [{"type": "key", "color": "blue", "pos": [2, 5]}], "task": ["red", "blue"]}"#;

#[test]
fn replay_prints_one_json_line_per_state() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("layout.json");
    std::fs::write(&path, LAYOUT).unwrap();
    let stdout = firl(&[
        "env",
        "replay",
        "--layout",
        path.to_str().unwrap(),
        "--actions",
        "forward,toggle,left,5",
    ]);
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    let mut ep = Episode::from_layout(&Layout::from_json(LAYOUT).unwrap()).unwrap();
    let actions = [
        Action::Forward,
        Action::Toggle,
        Action::Left,
        Action::Toggle,
    ];
    for (t, line) in lines.iter().enumerate() {
        let mut reward = 0.0;
        if t > 0 {
            reward = ep.step(actions[t - 1]).reward;
        }
        assert_eq!(line["step"], t);
        let obs: Vec<u8> = serde_json::from_value(line["obs"].clone()).unwrap();
        assert_eq!(obs, ep.observe().to_vec());
        let memory: Vec<i32> = serde_json::from_value(line["door_memory"].clone()).unwrap();
        assert_eq!(memory, ep.door_memory().raw(&ep.world).to_vec());
        let unseen: Vec<i32> = serde_json::from_value(line["unseen_cells"].clone()).unwrap();
        assert_eq!(unseen, ep.explored().unseen_sectors(&ep.world).to_vec());
        if t == 0 {
            // The red door two cells straight ahead, closed.
            assert_eq!(memory[..4], [1, 0, 2, 0]);
        }
        assert_eq!(line["reward"].as_f64().unwrap() as f32, reward);
        assert_eq!(line["done"], false);
    }
    assert_eq!(
        lines[2]["reward"], 1.0,
        "facing red after one step forward, toggle opens it in order"
    );
}

#[test]
fn bad_layout_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.json");
    std::fs::write(&path, r#"{"size": 9, "agent": {"pos": [0, 3], "dir": 0}}"#).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["env", "replay", "--layout", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("agent.pos"), "{stderr}");
}

#[test]
fn demo_record_writes_loadable_successful_demos() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.json");
    let stdout = firl(&[
        "demo",
        "record",
        "--order",
        "red,blue,yellow",
        "--episodes",
        "5",
        "--seed",
        "42",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(stdout.contains("recorded 5 demonstrations"), "{stdout}");
    let file: DemoFile = DemoFile::load(&path).unwrap();
    assert_eq!(file.demonstrations.len(), 5);
    assert!(
        file.demonstrations
            .iter()
            .all(|d| d.success && d.total_reward == 3.0 && d.steps.len() <= 28)
    );
    assert_eq!(
        file.minimal_obs_names,
        ["door_open.red", "door_open.blue", "door_open.yellow"]
    );
}

#[test]
fn stats_report_the_instructor_optimum() {
    let stdout = firl(&[
        "env",
        "stats",
        "--order",
        "red,blue,yellow",
        "--episodes",
        "2000",
        "--json",
    ]);
    let stats: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let solvable = stats["solvable"].as_u64().unwrap() as f64 / 2000.0;
    // An exact BFS finds ~1% of 3-door 9x9 layouts need more than 28 steps.
    assert!((0.97..0.999).contains(&solvable), "optimum {solvable}");
    assert_eq!(stats["max_steps"], 28);
}

#[test]
fn gate_check_separates_complete_pools_from_pools_with_a_gap() {
    // docs/firl.md's `firl gate-check`, short: one 3-door demonstration, fitted against the
    // complete pool and the three pools missing one of its doors' skills.
    let out = firl(&[
        "gate-check",
        "--doors",
        "3",
        "--demos",
        "1",
        "--episodes",
        "10",
    ]);
    let rows: Vec<&str> = out.lines().filter(|l| l.starts_with("| 3 |")).collect();
    assert_eq!(rows.len(), 4, "{out}");
    assert!(
        rows[0].contains("| complete |") && rows[0].contains("| pass |"),
        "{out}"
    );
    assert!(
        rows[1..]
            .iter()
            .all(|r| r.contains("| without ") && r.contains("| refuse (")),
        "{out}"
    );
    assert!(
        out.contains("gate: passed 1 of 1 complete-pool fits, refused 3 of 3 fits with a gap"),
        "{out}"
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["gate-check", "--doors", "9"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--doors: 9 is not 1..=6"));
}

/// One `train-skill` and one `eval-skill` for both worlds: a buttons skill trained through the
/// common command is evaluated by the common command (which tells its world from the package),
/// and each world refuses the other's flags by name.
#[test]
fn train_and_eval_skill_serve_both_worlds() {
    let dir = tempfile::tempdir().unwrap();
    let skill = dir.path().join("red");
    let skill = skill.to_str().expect("utf-8 temp path");
    let trained = firl(&[
        "train-skill",
        "--world",
        "buttons",
        "--color",
        "red",
        "--steps",
        "2048",
        "--envs",
        "4",
        "--eval-every",
        "0",
        "--eval-episodes",
        "5",
        "--quiet",
        "--out",
        skill,
    ]);
    assert!(
        trained.starts_with("press-red: 2048 env steps"),
        "{trained}"
    );
    assert!(dir.path().join("red/robot.json").is_file());
    let eval = firl(&["eval-skill", skill, "--episodes", "5"]);
    assert!(
        eval.starts_with("press-red: PressOne(red") && eval.contains("over 5 held-out episodes"),
        "{eval}"
    );
    let grid_flags = firl_fails(&[
        "train-skill",
        "--world",
        "buttons",
        "--color",
        "red",
        "--door-memory",
        "--out",
        skill,
    ]);
    assert!(
        grid_flags.contains("--door-memory: the grid world's"),
        "{grid_flags}"
    );
    let buttons_flags = firl_fails(&[
        "train-skill",
        "--color",
        "red",
        "--progress",
        "2",
        "--out",
        skill,
    ]);
    assert!(
        buttons_flags.contains("--progress: the buttons world's"),
        "{buttons_flags}"
    );
    let order = firl_fails(&["eval-skill", skill, "--order", "red,blue"]);
    assert!(order.contains("--order: the grid world's"), "{order}");

    // The world is what the skill reads and does, not its name: a door skill called
    // press-blue is played in the grid world (a name-based guess panicked on it), and asking
    // for the other world is refused by name.
    let renamed = dir.path().join("press-blue");
    std::fs::create_dir(&renamed).unwrap();
    let blue = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("skills/blue");
    for entry in std::fs::read_dir(&blue).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read(&path).unwrap();
        let text = if path.ends_with("skill.json") {
            String::from_utf8(text)
                .unwrap()
                .replace("\"open-blue\"", "\"press-blue\"")
                .into_bytes()
        } else {
            text
        };
        std::fs::write(renamed.join(path.file_name().unwrap()), text).unwrap();
    }
    let renamed = renamed.to_str().expect("utf-8 temp path");
    let eval = firl(&["eval-skill", renamed, "--episodes", "3"]);
    assert!(eval.starts_with("press-blue: success"), "{eval}");
    let wrong = firl_fails(&["eval-skill", renamed, "--world", "buttons"]);
    assert!(
        wrong.contains("--world buttons: press-blue is a skill of the opendoors world"),
        "{wrong}"
    );
}
