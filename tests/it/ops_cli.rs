//! The operator CLI: the real `firl` binary against an in-process server on 127.0.0.1:0 (real
//! sled database in a temp dir): every `skill`, `task`, `demo`, `fit` and `act` subcommand,
//! their `--json` output and the exit codes (docs/operator-cli.md's session is in ops_session.rs).

use super::service::config;
use firl::api::v1 as pb;
use firl::env::{Color, TaskSpec};
use firl::server::{Running, start};
use serde_json::Value;
use std::path::Path;
use std::process::Output;

/// A server on its own runtime (the test thread runs the binary and waits for it).
pub(super) struct Live {
    rt: tokio::runtime::Runtime,
    server: Option<Running>,
    addr: String,
    _dir: tempfile::TempDir,
}

impl Live {
    pub(super) fn start() -> Live {
        let dir = tempfile::tempdir().unwrap();
        let rt = tokio::runtime::Runtime::new().unwrap();
        let server = rt.block_on(start(&config(dir.path()))).unwrap();
        Live {
            addr: server.addr.to_string(),
            rt,
            server: Some(server),
            _dir: dir,
        }
    }

    /// The server's address, a bare host:port.
    pub(super) fn addr(&self) -> &str {
        &self.addr
    }

    /// Runs `firl ARGS --server ADDR` (a bare host:port).
    pub(super) fn run(&self, args: &[&str]) -> Output {
        let mut all = args.to_vec();
        all.extend(["--server", &self.addr]);
        firl_in(None, &all)
    }

    /// Runs it, requires exit code 0, returns stdout.
    pub(super) fn ok(&self, args: &[&str]) -> String {
        let out = self.run(args);
        assert_eq!(
            out.status.code(),
            Some(0),
            "firl {args:?}: {}",
            text(&out.stderr)
        );
        text(&out.stdout)
    }

    /// Runs it with `--json` and parses the one JSON document it prints.
    pub(super) fn json(&self, args: &[&str]) -> Value {
        let mut all = args.to_vec();
        all.push("--json");
        serde_json::from_str(&self.ok(&all)).unwrap()
    }

    /// Runs it with `--json`, parsing one JSON document per line (streaming commands).
    pub(super) fn json_lines(&self, args: &[&str]) -> (Option<i32>, Vec<Value>, String) {
        let mut all = args.to_vec();
        all.push("--json");
        let out = self.run(&all);
        let lines = text(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (out.status.code(), lines, text(&out.stderr))
    }

    fn client(&self) -> firl::client::Client {
        self.rt
            .block_on(firl::client::Client::connect(&self.addr))
            .unwrap()
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            self.rt.block_on(s.stop()).unwrap();
        }
    }
}

pub(super) use super::bin::output_in as firl_in;

pub(super) fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

pub(super) fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A built-in skill package of the pool the test server seeds, written to `dir/name` (as
/// `firl train-skill` writes one).
pub(super) fn package_dir(dir: &Path, name: &str, color_index: usize) -> std::path::PathBuf {
    let out = dir.join(name);
    // The pool the test server seeds, so that a package put as a new version of a seeded
    // skill reads and acts as its first version.
    let pool = config(dir).builtin_pool;
    pool.packages().unwrap()[color_index].save(&out).unwrap();
    out
}

pub(super) fn record(
    dir: &Path,
    name: &str,
    order: Vec<Color>,
    count: usize,
    seed: u64,
) -> std::path::PathBuf {
    let out = dir.join(name);
    firl::demo::record_with_instructor(&TaskSpec::open_doors(order), count, seed)
        .save(&out)
        .unwrap();
    out
}

fn names(list: &Value) -> Vec<String> {
    list.as_array()
        .unwrap()
        .iter()
        .map(|v| v["name"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn skill_commands_put_list_show_versions_deprecate() {
    let live = Live::start();
    let tmp = tempfile::tempdir().unwrap();

    let list = live.json(&["skill", "list"]);
    assert_eq!(list.as_array().unwrap().len(), 6);
    assert!(names(&list).contains(&"open-red".to_string()));
    let table = live.ok(&["skill", "list"]);
    assert!(
        table.starts_with("NAME") && table.contains("open-red"),
        "{table}"
    );

    // The seeded red skill as its package declares it.
    let seeded = config(tmp.path())
        .builtin_pool
        .packages()
        .unwrap()
        .remove(0);
    let red = live.json(&["skill", "show", "open-red"]);
    assert_eq!(red["version"], 1);
    assert_eq!(
        red["observation"]["kind"],
        seeded.meta.observation.kind.name()
    );
    assert_eq!(red["action"]["discrete"]["n"], 7);
    assert_eq!(
        red["network"]["sizes"],
        serde_json::json!(seeded.network.sizes)
    );

    // A package folder goes in under another name.
    let dir = package_dir(tmp.path(), "red", 0);
    let sha =
        firl::policy::skill::sha256_hex(&std::fs::read(dir.join("weights.safetensors")).unwrap());
    let args = [
        "skill",
        "put",
        path(&dir),
        "--name",
        "probe-red",
        "--label",
        "team=ops",
    ];
    let v1 = live.json(&args);
    assert_eq!(
        (v1["name"].as_str(), v1["version"].as_u64()),
        (Some("probe-red"), Some(1))
    );
    assert_eq!(v1["labels"]["team"], "ops");
    assert_eq!(v1["weights_sha256"], sha.as_str());
    // The same package again is the stored version; another description makes version 2,
    // which keeps the labels it does not name.
    assert_eq!(live.json(&args)["version"], 1);
    let v2 = live.json(&[
        "skill",
        "put",
        path(&dir),
        "--name",
        "probe-red",
        "--description",
        "retouched",
    ]);
    assert_eq!(
        (v2["version"].as_u64(), &v2["labels"]["team"]),
        (Some(2), &serde_json::json!("ops"))
    );
    let versions = live.json(&["skill", "versions", "probe-red"]);
    let numbers: Vec<u64> = versions
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["version"].as_u64().unwrap())
        .collect();
    assert_eq!(numbers, [1, 2]);

    let deprecated = live.json(&["skill", "deprecate", "probe-red", "2"]);
    assert_eq!(deprecated["deprecated"], true);
    assert_eq!(live.json(&["skill", "show", "probe-red"])["version"], 1);
    assert_eq!(
        live.json(&["skill", "show", "probe-red", "--version", "2"])["deprecated"],
        true
    );
    assert_eq!(
        names(&live.json(&["skill", "list", "--label", "team=ops"])),
        ["probe-red"]
    );
}

#[test]
fn task_demo_fit_and_act_commands() {
    let live = Live::start();
    let tmp = tempfile::tempdir().unwrap();

    let created = live.json(&[
        "task",
        "create",
        "doors",
        "--pool",
        "open-red,open-blue@1,open-yellow",
        "--max-epochs",
        "500",
        "--description",
        "red then blue then yellow",
    ]);
    let spec = &created["spec"];
    assert_eq!(
        spec["pool"][1],
        serde_json::json!({"name": "open-blue", "version": 1})
    );
    assert_eq!(spec["fit"]["max_epochs"], 500);
    assert_eq!(
        (spec["input"].as_str(), spec["auto_refit"].as_bool()),
        (Some("minimal"), Some(false))
    );
    assert_eq!(created["controller_version"], 0);

    // `task show --json`'s spec is a spec file for `task create --spec`.
    let spec_file = tmp.path().join("spec.json");
    let shown = live.json(&["task", "show", "doors"]);
    std::fs::write(&spec_file, shown["spec"].to_string()).unwrap();
    let copy = live.json(&["task", "create", "doors-copy", "--spec", path(&spec_file)]);
    assert_eq!(copy["spec"]["pool"], shown["spec"]["pool"]);
    assert_eq!(copy["spec"]["fit"], shown["spec"]["fit"]);
    let tasks = live.json(&["task", "list"]);
    let task_names: Vec<&str> = tasks
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["spec"]["name"].as_str().unwrap())
        .collect();
    assert_eq!(task_names, ["doors", "doors-copy"]);

    // Uploads: a firl-demos file (every demonstration, then one), and a JSON steps file.
    let order = vec![Color::Red, Color::Blue, Color::Yellow];
    let demos = record(tmp.path(), "demos.json", order.clone(), 2, 2_000_000_000);
    let uploaded = live.json(&["demo", "upload", "doors", path(&demos)]);
    assert_eq!(uploaded.as_array().unwrap().len(), 2);
    let one = live.json(&["demo", "upload", "doors", path(&demos), "--index", "1"]);
    assert_eq!(one[0]["steps"], uploaded[1]["steps"]);
    let file: firl::demo::DemoFile = firl::demo::DemoFile::load(&demos).unwrap();
    let steps: Vec<Value> = file.demonstrations[0]
        .steps
        .iter()
        .map(|s| {
            let w = firl::server::convert::pb_demo_step(s);
            serde_json::json!({"observation": w.observation, "minimal": w.minimal, "features": w.features,
                               "action": w.action, "reward": w.reward})
        })
        .collect();
    let steps_file = tmp.path().join("steps.json");
    let body = serde_json::json!({"feature_names": file.feature_names, "description": "by hand", "steps": steps});
    std::fs::write(&steps_file, body.to_string()).unwrap();
    let by_hand = live.json(&["demo", "upload", "doors", path(&steps_file)]);
    assert_eq!(
        (
            by_hand[0]["id"].as_u64(),
            by_hand[0]["description"].as_str()
        ),
        (Some(4), Some("by hand"))
    );
    assert_eq!(by_hand[0]["total_reward"], 3.0);
    assert_eq!(
        live.json(&["demo", "list", "doors"])
            .as_array()
            .unwrap()
            .len(),
        4
    );
    assert_eq!(
        live.json(&["demo", "delete", "doors", "4"])["deleted"],
        true
    );
    let left = live.json(&["demo", "list", "doors"]);
    let ids: Vec<u64> = left
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [1, 2, 3]);

    // A fit watched to its end (JSON lines), then listed, watched again and cancelled (a
    // finished job is unchanged).
    let (code, updates, stderr) = live.json_lines(&["fit", "start", "doors", "--watch"]);
    assert_eq!(code, Some(0), "{stderr}");
    let last = updates.last().unwrap();
    assert_eq!(
        (last["state"].as_str(), last["controller_version"].as_u64()),
        (Some("succeeded"), Some(1))
    );
    let job = last["id"].as_str().unwrap().to_string();
    let jobs = live.json(&["fit", "list", "--task", "doors"]);
    assert_eq!(jobs.as_array().unwrap().len(), 1);
    assert_eq!(jobs[0]["trigger"], "user");
    let (code, again, _) = live.json_lines(&["fit", "watch", &job]);
    assert_eq!(
        (code, again.last().unwrap()["state"].as_str()),
        (Some(0), Some("succeeded"))
    );
    assert_eq!(live.json(&["fit", "cancel", &job])["state"], "succeeded");
    let watched = live.ok(&["fit", "watch", &job]);
    assert!(
        watched.contains("succeeded") && watched.contains("version 1"),
        "{watched}"
    );

    // `act` answers as the server's Act does for the same observation.
    let episode = TaskSpec::open_doors(order).generate(3_000_000_000);
    let obs = firl::client::observation(&episode);
    let inline = serde_json::to_string(&obs.observation).unwrap();
    let minimal: Vec<String> = obs.minimal.iter().map(|v| v.to_string()).collect();
    let acted = live.json(&["act", "doors", &inline, "--minimal", &minimal.join(",")]);
    let mut client = live.client();
    let direct = live
        .rt
        .block_on(client.acting.act(pb::ActRequest {
            task: "doors".into(),
            controller_version: 0,
            observation: Some(obs.clone()),
            ..Default::default()
        }))
        .unwrap()
        .into_inner();
    assert_eq!(acted["action"], direct.action);
    let skill = direct.skill.unwrap();
    assert_eq!(
        acted["skill"],
        serde_json::json!({"name": skill.name, "version": skill.version})
    );
    assert_eq!(acted["controller_version"], 1);
    assert_eq!(acted["weights"].as_array().unwrap().len(), 3);
    let table = live.ok(&["act", "doors", &inline, "--minimal", &minimal.join(",")]);
    assert!(
        table.contains(&format!("{} version {}", skill.name, skill.version)),
        "{table}"
    );
    // The seeded skills read the door memory and unseen cells, which the server reckons from
    // the 147 image values: the reply's session state (hex) goes with the next step, and the
    // CLI answers that step as Act does with the same state.
    let state = acted["session_state"].as_str().unwrap().to_string();
    assert_eq!(hex::decode(&state).unwrap(), direct.session_state);
    assert!(!state.is_empty());
    let mut episode = episode;
    episode.step(firl::env::Action::from_index(direct.action as usize).unwrap());
    let next = firl::client::observation(&episode);
    let inline = serde_json::to_string(&next.observation).unwrap();
    let minimal: Vec<String> = next.minimal.iter().map(|v| v.to_string()).collect();
    let args = [
        "act",
        "doors",
        &inline,
        "--minimal",
        &minimal.join(","),
        "--session-state",
        &state,
    ];
    let acted = live.json(&args);
    let direct = live
        .rt
        .block_on(client.acting.act(pb::ActRequest {
            task: "doors".into(),
            observation: Some(next),
            session_state: direct.session_state,
            ..Default::default()
        }))
        .unwrap()
        .into_inner();
    assert_eq!(acted["action"], direct.action);
    assert_eq!(acted["session_state"], hex::encode(&direct.session_state));

    // Pools: printed, then edited (remove, add) in one UpdatePool.
    let pool = live.ok(&["task", "pool", "doors"]);
    assert!(
        pool.starts_with("SKILL") && pool.contains("open-blue") && pool.contains("latest"),
        "{pool}"
    );
    let edited = live.json(&[
        "task",
        "pool",
        "doors",
        "--remove",
        "open-blue",
        "--add",
        "open-green,open-red@1",
    ]);
    assert_eq!(
        edited["spec"]["pool"],
        serde_json::json!([{"name": "open-red", "version": 1}, {"name": "open-yellow", "version": 0},
                           {"name": "open-green", "version": 0}])
    );
    let shown = live.json(&["task", "show", "doors"]);
    assert_eq!(shown["controller"]["version"], 1);
    assert_eq!(shown["controller"]["skills"].as_array().unwrap().len(), 3);
}

#[test]
fn exit_codes_tell_refused_usage_unreachable_and_unsuccessful_fits() {
    let live = Live::start();
    let tmp = tempfile::tempdir().unwrap();
    let code = |out: &Output| out.status.code();

    // 1: the server refused; its code and message are printed.
    let out = live.run(&["skill", "show", "nope"]);
    assert_eq!(code(&out), Some(1));
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("NOT_FOUND") && stderr.contains("\"nope\""),
        "{stderr}"
    );
    let out = live.run(&["task", "create", "t", "--pool", "open-red,no-such-skill"]);
    let stderr = text(&out.stderr);
    assert_eq!(code(&out), Some(1), "{stderr}");
    assert!(
        stderr.contains("creating task \"t\"") && stderr.contains("pool[1]"),
        "{stderr}"
    );

    // 2: usage, found before anything is sent.
    for args in [
        vec!["skill", "list", "--server", "127.0.0.1"],
        vec!["task", "create", "t", "--input", "features"],
        vec!["demo", "upload", "t", "no-such-file.json"],
        vec!["act", "t", "[1, 2"],
        vec!["skill", "put", path(tmp.path())],
    ] {
        let out = firl_in(None, &args);
        assert_eq!(code(&out), Some(2), "{args:?}: {}", text(&out.stderr));
    }
    let out = live.run(&["demo", "upload", "t", "no-such-file.json"]);
    assert!(
        text(&out.stderr).contains("no-such-file.json"),
        "{}",
        text(&out.stderr)
    );

    // 3: nothing listens there.
    let closed = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let out = firl_in(None, &["skill", "list", "--server", &closed.to_string()]);
    assert_eq!(code(&out), Some(3), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("cannot connect"),
        "{}",
        text(&out.stderr)
    );

    // 4: a watched fit that ends CANCELLED.
    let mut client = live.client();
    live.rt.block_on(super::shutdown::slow_task(&mut client));
    let job = live.json(&["fit", "start", "slow"]);
    assert_eq!(job["trigger"], "user");
    let id = job["id"].as_str().unwrap();
    assert_eq!(live.json(&["fit", "cancel", id])["state"], "cancelled");
    let out = live.run(&["fit", "watch", id]);
    assert_eq!(code(&out), Some(4), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("ended CANCELLED"),
        "{}",
        text(&out.stderr)
    );

    // One address parser for every client command: URL and bare host:port alike.
    let url = format!("http://{}", live.addr);
    assert_eq!(
        code(&firl_in(None, &["skill", "list", "--server", &url])),
        Some(0)
    );
    assert_eq!(code(&live.run(&["health"])), Some(0));
    let quick = live.ok(&["quickstart", "--episodes", "2"]);
    assert!(quick.contains("success: "), "{quick}");
}
