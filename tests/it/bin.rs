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

/// A `firl serve` child process on 127.0.0.1 (port chosen by the OS, read from its log),
/// killed when dropped.
pub(super) struct ServerProcess {
    replica: firl::bench::local_cluster::Replica,
    pub(super) addr: String,
}

impl ServerProcess {
    /// `firl serve --no-seed` on `dir`.
    pub(super) fn start(dir: &Path) -> ServerProcess {
        Self::start_with(dir, &["--no-seed"])
    }

    /// `firl serve` on `dir` with `extra` flags.
    pub(super) fn start_with(dir: &Path, extra: &[&str]) -> ServerProcess {
        let replica = firl::bench::local_cluster::Replica::start(
            Path::new(env!("CARGO_BIN_EXE_firl")),
            dir,
            extra,
        )
        .expect("firl serve starts");
        let addr = replica.addr.clone();
        ServerProcess { replica, addr }
    }

    /// SIGKILL, checked to have been what ended it.
    pub(super) fn sigkill(mut self) {
        let status = self.replica.kill().expect("waits for the killed server");
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(libc::SIGKILL), "{status:?}");
    }
}
