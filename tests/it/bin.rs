//! Running the `firl` binary under test, for every test that drives the command line: one
//! place for how it is started and how its output is read.

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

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

/// A `firl serve` child process on 127.0.0.1 (port chosen by the OS, read from its log).
pub(super) struct ServerProcess {
    child: Child,
    pub(super) addr: String,
}

impl ServerProcess {
    /// `firl serve --no-seed` on `dir`.
    pub(super) fn start(dir: &Path) -> ServerProcess {
        Self::start_with(dir, &["--no-seed"])
    }

    /// `firl serve` on `dir` with `extra` flags.
    pub(super) fn start_with(dir: &Path, extra: &[&str]) -> ServerProcess {
        let mut child = command()
            .args(["serve", "--listen", "127.0.0.1:0"])
            .args(extra)
            .arg("--data-dir")
            .arg(dir)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starts firl serve");
        let stderr = child.stderr.take().expect("piped stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        // Reads the log until the server says where it listens, then keeps draining it so
        // the server never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut waiting = Some(tx);
            let mut log = Vec::new();
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if waiting.is_some() {
                    log.push(line.clone());
                    if line.contains("firl serving")
                        && let Some(addr) = line
                            .split_whitespace()
                            .find_map(|w| w.strip_prefix("addr="))
                        && let Some(tx) = waiting.take()
                    {
                        let _ = tx.send(Ok(addr.to_string()));
                    }
                }
            }
            if let Some(tx) = waiting {
                let _ = tx.send(Err(log.join("\n")));
            }
        });
        let addr = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(Ok(addr)) => addr,
            Ok(Err(log)) => panic!("firl serve ended before serving:\n{log}"),
            Err(e) => panic!("firl serve did not say where it listens: {e}"),
        };
        ServerProcess { child, addr }
    }

    pub(super) fn sigkill(mut self) {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: `pid` is our own child, not yet reaped (we wait for it just below).
        let rc = unsafe { libc::kill(pid, libc::SIGKILL) };
        assert_eq!(rc, 0, "kill: {}", std::io::Error::last_os_error());
        let status = self.child.wait().expect("waits for the killed server");
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(libc::SIGKILL), "{status:?}");
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        // A test that failed midway leaves no server behind (a reaped child ignores this).
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
