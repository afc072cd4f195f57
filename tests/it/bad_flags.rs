//! Values a local command cannot use are refused before any work, naming the flag (clap's
//! exit status 2 for a value out of its range, 1 for one that only the inputs rule out): they
//! panicked (an epoch divided by zero environments, a layer of width 0, NaN weights written
//! after a whole training run) or "succeeded" with a figure over 0 episodes.

use super::bin::output_in;

#[test]
fn bad_values_are_refused_naming_the_flag_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    // Short runs, should a case ever be accepted.
    let train = |extra: &[&'static str]| {
        let mut args = vec!["train-skill", "--color", "red", "--quiet", "--out", out];
        if !extra.contains(&"--steps") {
            args.extend(["--steps", "2048"]);
        }
        args.extend_from_slice(extra);
        args
    };
    let buttons = |extra: &[&'static str]| {
        let mut args = train(&["--world", "buttons"]);
        args.extend_from_slice(extra);
        args
    };
    let refused: Vec<(Vec<&str>, i32, &str)> = vec![
        (
            train(&["--envs", "0"]),
            2,
            "'--envs <ENVS>': must be at least 1",
        ),
        (
            train(&["--steps", "0"]),
            2,
            "'--steps <STEPS>': must be at least 1",
        ),
        (
            train(&["--hidden", "64,0"]),
            2,
            "'--hidden <HIDDEN>': must be at least 1",
        ),
        (
            train(&["--hidden", "100000"]),
            2,
            "100000 is wider than 65536",
        ),
        (
            train(&["--cell-embed", "100000"]),
            2,
            "'--cell-embed <CELL_EMBED>'",
        ),
        (
            train(&["--lr", "nan"]),
            2,
            "'--lr <LR>': nan is not a finite number",
        ),
        (train(&["--lr", "0"]), 2, "'--lr <LR>': 0 is not above 0"),
        (
            train(&["--gamma", "2"]),
            2,
            "'--gamma <GAMMA>': 2 is not in [0, 1]",
        ),
        (
            train(&["--entropy-coef=-1"]),
            2,
            "'--entropy-coef <ENTROPY_COEF>'",
        ),
        (
            train(&["--eval-episodes", "0"]),
            2,
            "'--eval-episodes <EVAL_EPISODES>'",
        ),
        (
            train(&["--val-episodes", "0"]),
            2,
            "'--val-episodes <VAL_EPISODES>'",
        ),
        (
            train(&["--eval-every", "0", "--stop-at", "0.9"]),
            1,
            "--stop-at: it stops at a periodic evaluation, and --eval-every 0 runs none",
        ),
        (
            train(&["--stop-at", "0"]),
            2,
            "0 is reached before any training",
        ),
        (
            train(&["--hidden-starts", "2"]),
            2,
            "'--hidden-starts <HIDDEN_STARTS>'",
        ),
        (
            train(&["--door-memory", "--prior-views", "nan"]),
            2,
            "'--prior-views <PRIOR_VIEWS>'",
        ),
        (
            buttons(&["--init-log-std=-1e30"]),
            2,
            "-1e30 is not in [-20, 5]",
        ),
        (
            buttons(&["--progress", "inf"]),
            2,
            "'--progress <PROGRESS>'",
        ),
        (
            vec!["eval-skill", "skills/red", "--order", "red,red"],
            1,
            "--order: task order lists red twice",
        ),
        (
            vec!["eval-skill", "skills/red", "--episodes", "0"],
            2,
            "'--episodes <EPISODES>'",
        ),
        (
            vec!["eval-pool", "--skills", "skills/robot"],
            1,
            "--skills: press-red is not a grid-world skill",
        ),
        (
            vec!["render", "--skill", "skills/robot/red", "--out", out],
            1,
            "--skill: press-red is not a skill of the opendoors world",
        ),
        (
            vec![
                "render",
                "--world",
                "buttons",
                "--skill",
                "skills/red",
                "--out",
                out,
            ],
            1,
            "--skill: open-red is not a skill of the buttons world",
        ),
        (
            vec!["render", "--actions", "forward,,left", "--out", out],
            1,
            "--actions: item 2 is empty",
        ),
        (vec!["gate-check", "--demos", "0"], 2, "'--demos <DEMOS>'"),
        (
            vec!["gate-check", "--episodes", "0"],
            2,
            "'--episodes <EPISODES>'",
        ),
        (
            vec!["reproduce", "--quick", "--ppo-steps", "0"],
            2,
            "'--ppo-steps <PPO_STEPS>'",
        ),
        (
            vec!["buttons", "fit", "--epsilon", "nan"],
            2,
            "'--epsilon <EPSILON>'",
        ),
        (
            vec!["buttons", "bc", "--epochs", "0"],
            2,
            "'--epochs <EPOCHS>'",
        ),
        (
            vec!["demo", "record", "--episodes", "0", "--out", out],
            2,
            "'--episodes <EPISODES>'",
        ),
        (
            vec!["bench", "service", "--requests", "0"],
            2,
            "'--requests <REQUESTS>'",
        ),
        (
            vec!["bench", "service", "--seconds", "0"],
            2,
            "'--seconds <SECONDS>'",
        ),
        (
            vec!["bench", "fit", "--repeats", "0"],
            2,
            "'--repeats <REPEATS>'",
        ),
    ];
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (args, code, says) in &refused {
        let done = output_in(Some(root), args);
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(*code), "firl {args:?}: {stderr}");
        assert!(stderr.contains(says), "firl {args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "firl {args:?}: {stderr}");
    }
    assert!(
        !std::path::Path::new(out).exists(),
        "a refused command wrote its output"
    );
}

/// A demonstrations file whose task no world can play is refused when it is read, naming
/// the file and the field (`fit --eval-episodes` panicked on it after the fit).
#[test]
fn a_demonstrations_file_with_an_impossible_task_is_refused_on_reading() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("d.json");
    let good = good.to_str().unwrap();
    let recorded = output_in(None, &["demo", "record", "--episodes", "1", "--out", good]);
    assert!(recorded.status.success(), "{recorded:?}");
    let mut file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(good).unwrap()).unwrap();
    file["task"]["size"] = 1000.into();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, file.to_string()).unwrap();
    let bad = bad.to_str().unwrap();
    let done = output_in(None, &["fit", "--demos", bad, "--eval-episodes", "3"]);
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("{bad}: task: size must be 5..=32, got 1000")),
        "{stderr}"
    );
}

/// List flags left out still mean "none": `env show` and `env replay` default `--actions` to
/// one empty item, which the empty-item check above must not refuse.
#[test]
fn list_flags_left_out_mean_none() {
    let shown = output_in(None, &["env", "show"]);
    assert!(shown.status.success(), "{shown:?}");
    let shown = output_in(None, &["env", "show", "--actions", ""]);
    assert!(shown.status.success(), "{shown:?}");
}
