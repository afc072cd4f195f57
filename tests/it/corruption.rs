//! Issue 20 item 1 and the corruption suite: damage to a data directory is refused when the
//! store opens (what `firl serve` does first) or reported by `firl admin verify`, never
//! silent. A directory is made by a real server (the built-in skills, four tasks, a
//! demonstration each, all acknowledged), then copied and damaged: one byte flipped at every
//! 1% of the database file and of each blob, truncations, deleted files. For each, the copy
//! must either be refused at open, or be reported by verify, or read back exactly as made.

use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::env::{Color, TaskSpec};
use firl::store::Store;
use std::path::{Path, PathBuf};
use std::process::Command;

/// What a readable directory holds: record counts per kind and the task names.
#[derive(Debug, PartialEq)]
struct Contents {
    records: Vec<(&'static str, usize)>,
    tasks: Vec<String>,
    problems: usize,
}

/// The built-in skills, four tasks with eight instructor demonstrations each (about 1.5 MB
/// of records, so the database spans several of sled's segments), all acknowledged.
async fn make_library(dir: &Path) {
    let server = firl::server::start(&config(dir)).await.unwrap();
    let mut client = connect(server.addr).await;
    let doors = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    for i in 0..4 {
        let task = format!("task-{i}");
        let mut spec = paper_task_spec(&task);
        spec.auto_refit = false;
        client
            .tasks
            .create_task(pb::CreateTaskRequest { spec: Some(spec) })
            .await
            .unwrap();
        for demo in firl::demo::record_with_instructor(&doors, 8, i).demonstrations {
            client.upload_demo(&task, &demo, 16).await.unwrap();
        }
    }
    server.stop().await.unwrap();
}

fn contents(dir: &Path) -> anyhow::Result<Contents> {
    let store = Store::open(dir)?;
    let report = firl::service::verify::verify(&store)?;
    Ok(Contents {
        records: report.records.clone(),
        tasks: store.tasks()?.into_iter().map(|t| t.name).collect(),
        problems: report.problems.len(),
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

#[derive(Debug, Default)]
struct Tally {
    refused: usize,
    why: std::collections::BTreeMap<&'static str, usize>,
    reported: usize,
    intact: usize,
    silent: Vec<String>,
}

impl Tally {
    /// Damages a copy of `pristine` with `damage` and classifies what the store makes of it.
    fn try_damage(
        &mut self,
        pristine: &Path,
        expected: &Contents,
        what: &str,
        damage: impl Fn(&Path),
    ) {
        let work = tempfile::tempdir().unwrap();
        let dir = work.path().join("data");
        copy_dir(pristine, &dir);
        damage(&dir);
        match contents(&dir) {
            Err(e) => {
                let text = format!("{e:#}");
                let why = if text.contains("lost acknowledged writes") {
                    "lost acknowledged writes (witness)"
                } else if text.contains("it is damaged") {
                    "sled found corrupt data"
                } else if text.contains("witness") {
                    "witness or database missing"
                } else {
                    "other"
                };
                if why == "other" {
                    println!("refused {what}: {text}");
                }
                *self.why.entry(why).or_default() += 1;
                self.refused += 1;
            }
            Ok(c) if c.problems > 0 => self.reported += 1,
            Ok(c) if c == *expected => self.intact += 1,
            Ok(c) => self.silent.push(format!("{what}: {c:?}")),
        }
    }
}

fn flip(path: &Path, at: u64) {
    let mut bytes = std::fs::read(path).unwrap();
    let i = (at as usize).min(bytes.len() - 1);
    bytes[i] ^= 0x5a;
    std::fs::write(path, bytes).unwrap();
}

fn blobs(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.join("blobs")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(d).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out.sort();
    out
}

/// A byte flipped at every 1% of the database file, of each blob, truncations and deleted
/// files: none is silent. Prints the tally.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_damage_is_refused_or_reported_never_silent() {
    let made = tempfile::tempdir().unwrap();
    let pristine = made.path().join("data");
    make_library(&pristine).await;
    // Read from a copy: opening a sled database writes a snapshot, and the damage must meet
    // the directory as the server left it.
    let expected = {
        let copy = made.path().join("copy");
        copy_dir(&pristine, &copy);
        contents(&copy).unwrap()
    };
    assert_eq!(expected.problems, 0);
    assert_eq!(expected.tasks.len(), 4);
    let db_file = Path::new("db").join("db");
    // sled preallocates its segments: the used extent ends at the last non-zero byte.
    let bytes = std::fs::read(pristine.join(&db_file)).unwrap();
    let len = bytes.iter().rposition(|&b| b != 0).unwrap() as u64 + 1;
    println!("db/db: {} bytes, {len} of them used", bytes.len());

    let mut db = Tally::default();
    for percent in 0..100 {
        let at = len * percent / 100;
        db.try_damage(
            &pristine,
            &expected,
            &format!("db/db byte {at} ({percent}%)"),
            |d| flip(&d.join(&db_file), at),
        );
    }
    println!("db/db ({len} bytes), a byte flipped at every 1%: {db:?}");
    assert!(db.silent.is_empty(), "silent losses: {:#?}", db.silent);
    assert!(db.refused > 0, "{db:?}");
    // The same after the directory was opened once more (sled wrote a snapshot).
    let reopened = made.path().join("copy");
    let mut again = Tally::default();
    for percent in 0..100 {
        let at = len * percent / 100;
        again.try_damage(
            &reopened,
            &expected,
            &format!("reopened db/db byte {at}"),
            |d| flip(&d.join(&db_file), at),
        );
    }
    println!("the same after a reopen: {again:?}");
    assert!(
        again.silent.is_empty(),
        "silent losses: {:#?}",
        again.silent
    );

    let mut cut = Tally::default();
    for percent in [1, 10, 25, 50, 75, 90, 99] {
        let at = len * percent / 100;
        cut.try_damage(
            &pristine,
            &expected,
            &format!("db/db cut at {percent}%"),
            |d| {
                let f = std::fs::OpenOptions::new()
                    .write(true)
                    .open(d.join(&db_file))
                    .unwrap();
                f.set_len(at).unwrap();
            },
        );
    }
    println!("db/db truncated at 1..99%: {cut:?}");
    assert!(cut.silent.is_empty(), "silent losses: {:#?}", cut.silent);

    let mut blob = Tally::default();
    let blob_files = blobs(&pristine);
    assert!(!blob_files.is_empty());
    for file in &blob_files {
        let rel = file.strip_prefix(&pristine).unwrap().to_path_buf();
        let blen = std::fs::metadata(file).unwrap().len();
        for percent in (0..100).step_by(10) {
            let at = blen * percent / 100;
            blob.try_damage(
                &pristine,
                &expected,
                &format!("{} at {percent}%", rel.display()),
                |d| flip(&d.join(&rel), at),
            );
        }
    }
    println!(
        "{} blobs, a byte flipped at every 10%: {blob:?}",
        blob_files.len()
    );
    assert!(blob.silent.is_empty(), "silent losses: {:#?}", blob.silent);
    assert_eq!(blob.intact, 0, "a flipped blob byte always shows: {blob:?}");

    let mut gone = Tally::default();
    let first_blob = blob_files[0].strip_prefix(&pristine).unwrap().to_path_buf();
    for (what, rel) in [
        ("the witness", PathBuf::from(firl::store::witness::FILE)),
        ("the database", PathBuf::from("db")),
        ("a blob", first_blob),
        ("sled's conf", Path::new("db").join("conf")),
    ] {
        gone.try_damage(&pristine, &expected, &format!("deleted {what}"), |d| {
            let p = d.join(&rel);
            if p.is_dir() {
                std::fs::remove_dir_all(p).unwrap();
            } else {
                std::fs::remove_file(p).unwrap();
            }
        });
    }
    println!("deleted files: {gone:?}");
    assert!(gone.silent.is_empty(), "silent losses: {:#?}", gone.silent);
    // sled rewrites a missing conf with its defaults, and everything reads back.
    assert!(gone.intact <= 1, "{gone:?}");
}

/// The reproduction through the binaries: a flip in the middle of the database makes
/// `firl admin verify` fail naming the loss and `firl serve` refuse to start; `firl admin
/// accept-database` takes the database as it is, after which both run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_and_verify_refuse_a_database_that_lost_acknowledged_writes() {
    let made = tempfile::tempdir().unwrap();
    let dir = made.path().join("data");
    make_library(&dir).await;
    let db_file = dir.join("db").join("db");
    let bytes = std::fs::read(&db_file).unwrap();
    let len = bytes.iter().rposition(|&b| b != 0).unwrap() as u64 + 1;
    // Flips from the middle on until one loses data (most do; sled cannot tell them from a
    // torn tail).
    let firl = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_firl"))
            .args(args)
            .arg(&dir)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stderr).to_string()
            + &String::from_utf8_lossy(&out.stdout);
        (out.status.code(), text)
    };
    let pristine = made.path().join("pristine");
    copy_dir(&dir, &pristine);
    let mut refused = None;
    for percent in 50..100 {
        std::fs::remove_dir_all(&dir).unwrap();
        copy_dir(&pristine, &dir);
        flip(&db_file, len * percent / 100);
        let (code, text) = firl(&["admin", "verify", "--data-dir"]);
        if code != Some(0) {
            refused = Some(text);
            break;
        }
    }
    let text = refused.expect("some flip from the middle on damages the database");
    println!("{text}");
    assert!(
        text.contains("lost acknowledged writes") || text.contains("opening database"),
        "{text}"
    );
    let (code, serve) = firl(&["serve", "--listen", "127.0.0.1:0", "--data-dir"]);
    assert_eq!(code, Some(1), "{serve}");
    assert!(serve.contains("error:"), "{serve}");
    if text.contains("lost acknowledged writes") {
        assert!(serve.contains("lost acknowledged writes"), "{serve}");
        let (code, accepted) = firl(&["admin", "accept-database", "--data-dir"]);
        assert_eq!(code, Some(0), "{accepted}");
        assert!(accepted.contains("no problems found"), "{accepted}");
    }
}
