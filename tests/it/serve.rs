//! Issue 13 defect 9: `firl serve` on a busy address fails before touching the data
//! directory; logs carry no colour codes off a terminal; `firl … | head` ends quietly.

use super::cli::LAYOUT;
use super::service::config;
use std::io::BufRead;
use std::process::{Command, Stdio};

fn entries(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect()
}

/// The listener is bound before the store is opened, migrated or seeded: a busy port leaves
/// a fresh data directory as it was (absent, or empty) and the error names the address, both
/// from `server::start` and from the binary.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_busy_port_fails_before_touching_the_data_dir() {
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let absent = dir.path().join("data");
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    for data in [&absent, &empty] {
        let mut cfg = config(data);
        cfg.listen = addr;
        let err = firl::server::start(&cfg).await.err().expect("must fail");
        let msg = format!("{err:#}");
        assert!(msg.contains(&addr.to_string()), "{msg}");
    }
    assert!(!absent.exists());
    assert!(entries(&empty).is_empty());

    let out = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["serve", "--listen", &addr.to_string(), "--data-dir"])
        .arg(&absent)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("binding {addr}")), "{stderr}");
    assert!(!absent.exists());
    drop(busy);
}

/// Logs written to a pipe have no ANSI colour codes: the server's log up to "firl serving".
#[test]
fn logs_off_a_terminal_have_no_colour_codes() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--no-seed",
            "--data-dir",
        ])
        .arg(dir.path())
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut log = String::new();
    for line in std::io::BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        log.push_str(&line);
        log.push('\n');
        if line.contains("firl serving") {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(log.contains("firl serving"), "{log}");
    assert!(!log.contains('\u{1b}'), "colour codes in {log:?}");
}

/// Printing into a pipe whose reader is gone (`firl … | head`) ends the process quietly (by
/// SIGPIPE's default action, as Unix tools do), without a panic or any message. The reader
/// is closed before the command starts, so its first line already meets EPIPE.
#[test]
fn printing_into_a_closed_pipe_ends_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let layout = dir.path().join("layout.json");
    std::fs::write(&layout, LAYOUT).unwrap();
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args([
            "env",
            "replay",
            "--actions",
            "left,left,forward",
            "--layout",
        ])
        .arg(&layout)
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.is_empty(), "{stderr}");
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert!(
            out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
            "{:?}",
            out.status
        );
    }
}
