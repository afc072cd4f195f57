//! Running the `firl` binary under test, for every test that drives the command line: one
//! place for how it is started and how its output is read.

use std::path::Path;
use std::process::{Command, Output};

/// The binary as a command to add arguments, environment and a directory to.
pub(super) fn command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_firl"))
}

/// Runs `firl args…` (in `dir` when given) and returns its output, whatever its exit status.
pub(super) fn output_in(dir: Option<&Path>, args: &[&str]) -> Output {
    let mut cmd = command();
    if let Some(d) = dir {
        cmd.current_dir(d);
    }
    cmd.args(args).output().expect("runs firl")
}

/// Runs `firl args…`, requires it to succeed and returns its stdout.
pub(super) fn succeeds(args: &[&str]) -> String {
    let out = output_in(None, args);
    assert!(
        out.status.success(),
        "firl {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

/// Runs `firl args…`, requires it to fail and returns its stderr.
pub(super) fn fails(args: &[&str]) -> String {
    let out = output_in(None, args);
    assert!(!out.status.success(), "firl {args:?} succeeded");
    String::from_utf8(out.stderr).expect("utf-8")
}

/// [`output_in`] off the async runtime's threads (for tests that also run a server).
pub(super) async fn output_async(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        output_in(None, &args)
    })
    .await
    .expect("the firl process ran")
}
