//! `firl reproduce --quick`: the whole pipeline at CI size, and FIRL's one-demo result.

#[test]
fn quick_reproduction_writes_every_table_and_firl_succeeds_from_one_demo() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().expect("utf-8 temp path");
    super::cli::firl(&["reproduce", "--quick", "--out", out]);
    for f in [
        "results.md",
        "table2.csv",
        "ablation.csv",
        "auto_minimization.csv",
        "harder.csv",
        "learning_curves.csv",
        "learning_curves.png",
        "ablation.png",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    // table2.csv: the FIRL(O+R) row's success column is "mean ± std" in percent, over held-out
    // episodes (seeds disjoint from the demonstration's).
    let csv = std::fs::read_to_string(dir.path().join("table2.csv")).unwrap();
    let row = csv
        .lines()
        .find(|l| l.starts_with("FIRL(O+R) ("))
        .expect("FIRL row");
    let cells: Vec<&str> = row.split(',').collect();
    assert_eq!(cells[1], "1", "one demonstration");
    assert_eq!(cells[2], "0", "no environment steps");
    let success: f64 = cells[4].split(' ').next().unwrap().parse().unwrap();
    assert!(success > 60.0, "FIRL success {success}% from one demo");
    let md = std::fs::read_to_string(dir.path().join("results.md")).unwrap();
    assert!(md.contains("Ablation") && md.contains("Harder than the paper"));
}

/// `firl reproduce --world buttons`, small, run outside the repository: the buttons pool is
/// built in as the grid pools are (it stopped with "reading skills/robot/red/skill.json").
#[test]
fn buttons_reproduction_runs_outside_the_repository() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
        .current_dir(dir.path())
        .args(["reproduce", "--world", "buttons", "--quick", "--seeds", "1"])
        .args(["--episodes", "5", "--ppo-steps", "2048", "--out", "r"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // The same driver as the grid world's: one CSV per table, per-seed data beside them.
    let results = dir.path().join("r/buttons");
    for f in [
        "results.md",
        "table2.csv",
        "table2_seeds.csv",
        "epsilon_sweep.csv",
        "epsilon_sweep_seeds.csv",
    ] {
        assert!(results.join(f).is_file(), "{f} missing; {stderr}");
    }
    let md = std::fs::read_to_string(results.join("results.md")).unwrap();
    assert!(md.contains("### Table 2, the buttons world") && md.contains("### ε sweep"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("(2 tables)"), "{stdout}");
}
