//! `firl teach` driven as a person drives it: the real binary in an 80×24 tmux pane, keys sent
//! with send-keys, the screen read with capture-pane, against a real in-process server; and
//! its screen at 60×18 with NO_COLOR set.

use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::demo::DemoFile;
use firl::env::{Action, Color, TaskSpec};
use std::process::Command;
use std::time::{Duration, Instant};

/// A tmux session of this test, killed when dropped.
struct Pane {
    name: String,
}

impl Pane {
    fn start(command: &str) -> Pane {
        Pane::start_sized(command, "main", (80, 24))
    }

    /// A pane of `size` (columns, rows); `tag` tells this test's sessions apart.
    fn start_sized(command: &str, tag: &str, size: (u16, u16)) -> Pane {
        let found = Command::new("sh").args(["-c", "command -v tmux"]).output();
        assert!(
            found.is_ok_and(|o| o.status.success()),
            "tmux is not installed: the firl teach test drives the app in tmux \
             (apt-get install tmux; .ci/run installs it)"
        );
        let name = format!("firl-teach-{}-{tag}", std::process::id());
        let (w, h) = (size.0.to_string(), size.1.to_string());
        let ok = Command::new("tmux")
            .args([
                "new-session",
                "-d",
                "-s",
                &name,
                "-x",
                &w,
                "-y",
                &h,
                command,
            ])
            .status()
            .unwrap();
        assert!(ok.success(), "tmux new-session failed");
        Pane { name }
    }

    fn keys(&self, keys: &[&str]) {
        for k in keys {
            let ok = Command::new("tmux")
                .args(["send-keys", "-t", &self.name, k])
                .status()
                .unwrap();
            assert!(ok.success(), "tmux send-keys {k}");
        }
    }

    fn screen(&self) -> String {
        self.capture(false)
    }

    /// The screen's text; with `escapes`, with the attributes and colours it was drawn with.
    fn capture(&self, escapes: bool) -> String {
        let flags = if escapes { "-pe" } else { "-p" };
        let out = Command::new("tmux")
            .args(["capture-pane", flags, "-t", &self.name])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn alternate_screen(&self) -> bool {
        let out = Command::new("tmux")
            .args(["display-message", "-p", "-t", &self.name, "#{alternate_on}"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).trim() == "1"
    }

    /// Waits (polling, at most `secs`) until the screen shows `text` and has stopped
    /// changing (a capture can land while the app is half-way through drawing a frame);
    /// returns the screen.
    async fn wait_for(&self, text: &str, secs: u64) -> String {
        let deadline = Instant::now() + Duration::from_secs(secs);
        let mut last = String::new();
        loop {
            let screen = self.screen();
            if screen.contains(text) && screen == last {
                return screen;
            }
            last = screen.clone();
            assert!(
                Instant::now() < deadline,
                "the screen never showed {text:?}; it shows:\n{screen}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

impl Drop for Pane {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.name])
            .status();
    }
}

fn key_of(a: Action) -> &'static str {
    match a {
        Action::Left => "Left",
        Action::Right => "Right",
        Action::Forward => "Up",
        Action::Toggle => "Space",
        Action::Pickup => "PageUp",
        Action::Drop => "PageDown",
        Action::Done => "Enter",
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_person_teaches_a_door_in_tmux_and_the_fitted_agent_replays() {
    let dir = tempfile::tempdir().unwrap();
    let server = firl::server::start(&config(dir.path())).await.unwrap();
    let demos = dir.path().join("kept.json");
    let seed = 11;
    let command = format!(
        "{} teach --server http://{} --order red --seed {seed} --task taught --create-task \
         --out {} --replay-delay-ms 40; sleep 120",
        env!("CARGO_BIN_EXE_firl"),
        server.addr,
        demos.display()
    );
    let pane = Pane::start(&command);
    let first = pane.wait_for("step 0/14", 30).await;
    assert!(
        first.contains("Order: red") && first.contains("k keep"),
        "{first}"
    );
    assert!(
        pane.alternate_screen(),
        "the app runs on the alternate screen"
    );

    // A wrong move first, then a restart, then the instructor's optimal actions as keys.
    pane.keys(&["Left"]);
    pane.wait_for("step 1/14", 10).await;
    pane.keys(&["n"]);
    pane.wait_for("restarted", 10).await;
    let spec = TaskSpec::open_doors(vec![Color::Red]);
    let plan = firl::env::instructor::plan_within_limit(&spec.generate(seed)).unwrap();
    let keys: Vec<&str> = plan.iter().map(|&a| key_of(a)).collect();
    pane.keys(&keys);
    let over = pane.wait_for("Episode over: success, return 1", 10).await;
    assert!(over.contains(&format!("step {}/14", plan.len())), "{over}");
    pane.keys(&["k"]);
    pane.wait_for("Kept 1 · discarded 0 · uploaded 0", 10).await;
    pane.wait_for(&format!("Episode {} · step 0/14", seed + 1), 10)
        .await;

    // Saved as a firl-demos file: the demonstration of exactly those actions.
    pane.keys(&["s"]);
    pane.wait_for("Saved 1 demonstrations", 10).await;
    let file = DemoFile::load(&demos).unwrap();
    assert_eq!(file.recorder, "person-teach");
    let same = firl::demo::record_with_instructor(&spec, 1, seed);
    assert_eq!(file.demonstrations, same.demonstrations);

    // Uploaded (the task created on the way), fitted and watched, then the agent replays.
    pane.keys(&["u"]);
    pane.wait_for("uploaded 1", 30).await;
    pane.keys(&["f"]);
    let fitted = pane.wait_for("controller v1", 120).await;
    assert!(
        fitted.contains("100%"),
        "the progress gauge is full:\n{fitted}"
    );
    pane.keys(&["r"]);
    let replayed = pane.wait_for("The agent's episode", 60).await;
    assert!(replayed.contains("Agent replay, seed"), "{replayed}");
    assert!(
        replayed.contains("by open-"),
        "the chooser skill is shown:\n{replayed}"
    );
    pane.keys(&["Space"]);
    pane.wait_for("Back to your episode", 10).await;

    // The server holds the demonstration and the controller.
    let mut client = connect(server.addr).await;
    let listed = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest {
            task: "taught".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.demonstrations.len(), 1);
    assert_eq!(listed.demonstrations[0].steps as usize, plan.len());
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "taught".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, 1);

    // A clean exit leaves the alternate screen and prints a summary.
    pane.keys(&["q"]);
    let after = pane
        .wait_for("firl teach: 1 kept, 0 discarded, 1 uploaded, saved to", 10)
        .await;
    assert!(
        !pane.alternate_screen(),
        "the terminal is restored:\n{after}"
    );
    drop(pane);
    server.stop().await.unwrap();
}

/// At 60×18 with NO_COLOR: the whole grid with its column and row numbers, each door by its
/// colour letter, every key of the legend, and not one colour sequence on the screen.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_60x18_without_colour_the_grid_the_door_letters_and_all_keys_show() {
    let dir = tempfile::tempdir().unwrap();
    let command = format!(
        "NO_COLOR=1 {} teach --order red,blue,yellow --seed 3 --out {}; sleep 120",
        env!("CARGO_BIN_EXE_firl"),
        dir.path().join("kept.json").display()
    );
    let pane = Pane::start_sized(&command, "no-colour", (60, 18));
    let screen = pane.wait_for("step 0/28", 30).await;
    let keys = [
        "←/→ turn",
        "↑ forward",
        "space toggle",
        "PgUp/p pick up",
        "PgDn/d drop",
        "Enter done",
        "k keep",
        "x discard",
        "n restart",
        "s save",
        "u upload",
        "f fit",
        "r replay agent",
        "o take over",
        "q quit",
    ];
    for key in keys {
        assert!(screen.contains(key), "the legend lacks {key:?}:\n{screen}");
    }
    // Seed 3's three doors, on row 6: red in column 1, blue and yellow side by side in 5 and 6.
    let lines: Vec<&str> = screen.lines().collect();
    assert!(lines[1].contains("0 1 2 3 4 5 6 7 8"), "{screen}");
    let row6 = lines.iter().find(|l| l.starts_with("│6 ")).expect("row 6");
    assert!(row6.contains("░░▮R· · · ▮B▮Y· ░░"), "{screen}");
    assert!(lines.iter().any(|l| l.starts_with("│8 ░░")), "{screen}");
    let styled = pane.capture(true);
    assert!(
        !styled.contains("[38;") && !styled.contains("[48;"),
        "NO_COLOR: colour sequences on the screen:\n{styled:?}"
    );
    pane.keys(&["q"]);
    pane.wait_for("firl teach: 0 kept", 10).await;
}
