//! A cluster on loopback made of child processes: etcd members (Debian's `etcd-server`
//! binary, data in a temp dir) and `firl serve` replicas sharing a library in them. What
//! `firl bench cluster` measures, and what the tests start.

use anyhow::{Context, Result, bail};
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The etcd binary: `FIRL_ETCD` when set, else `etcd` on PATH.
pub fn etcd_binary() -> Result<PathBuf> {
    if let Ok(p) = std::env::var("FIRL_ETCD") {
        return Ok(PathBuf::from(p));
    }
    let found = Command::new("sh").args(["-c", "command -v etcd"]).output();
    match found {
        Ok(out) if out.status.success() => Ok(PathBuf::from(
            String::from_utf8_lossy(&out.stdout).trim().to_string(),
        )),
        _ => bail!(
            "no etcd binary: set FIRL_ETCD, or put etcd 3.4+ on PATH (Debian: apt-get install etcd-server)"
        ),
    }
}

/// A free loopback port (bound and released; the child binds it a moment later).
fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A scratch directory, on tmpfs when there is one (etcd fsyncs every write).
fn scratch() -> Result<tempfile::TempDir> {
    Ok(match Path::new("/dev/shm").is_dir() {
        true => tempfile::tempdir_in("/dev/shm")?,
        false => tempfile::tempdir()?,
    })
}

/// One etcd member, killed when dropped.
pub struct EtcdMember {
    binary: PathBuf,
    child: Option<Child>,
    pub name: String,
    pub client_url: String,
    peer_url: String,
    /// `name=peer_url,…` of the whole cluster.
    cluster: String,
    extra: Vec<String>,
    data: PathBuf,
    _dir: tempfile::TempDir,
}

impl EtcdMember {
    fn spawn(&mut self, state: &str) -> Result<()> {
        let mut cmd = Command::new(&self.binary);
        cmd.args(["--name", &self.name])
            .arg("--data-dir")
            .arg(&self.data)
            .args(["--listen-client-urls", &self.client_url])
            .args(["--advertise-client-urls", &self.client_url])
            .args(["--listen-peer-urls", &self.peer_url])
            .args(["--initial-advertise-peer-urls", &self.peer_url])
            .args(["--initial-cluster", &self.cluster])
            .args(["--initial-cluster-state", state])
            .args(["--initial-cluster-token", "firl-local"])
            .args(["--logger", "zap", "--log-level", "error"])
            // Without compaction etcd keeps every revision until its quota fills.
            .args(["--auto-compaction-mode", "revision"])
            .args(["--auto-compaction-retention", "1000"])
            .args(&self.extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        self.child = Some(
            cmd.spawn()
                .with_context(|| format!("starting {}", self.binary.display()))?,
        );
        Ok(())
    }

    /// SIGKILL (a crash).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Starts the member again on its data (after [`EtcdMember::kill`]).
    pub fn restart(&mut self) -> Result<()> {
        self.kill();
        self.spawn("existing")
    }
}

impl Drop for EtcdMember {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `n` members of the etcd `binary` forming one cluster on loopback, with `extra` flags
/// each, answering before this returns.
pub fn etcd_cluster(binary: &Path, n: usize, extra: &[&str]) -> Result<Vec<EtcdMember>> {
    for _attempt in 0..3 {
        let mut ports = Vec::new();
        for _ in 0..n {
            ports.push((free_port()?, free_port()?));
        }
        let cluster = ports
            .iter()
            .enumerate()
            .map(|(i, (_, p))| format!("m{i}=http://127.0.0.1:{p}"))
            .collect::<Vec<_>>()
            .join(",");
        let mut members = Vec::new();
        for (i, (c, p)) in ports.iter().enumerate() {
            let dir = scratch()?;
            members.push(EtcdMember {
                binary: binary.to_path_buf(),
                child: None,
                name: format!("m{i}"),
                client_url: format!("http://127.0.0.1:{c}"),
                peer_url: format!("http://127.0.0.1:{p}"),
                cluster: cluster.clone(),
                extra: extra.iter().map(|a| a.to_string()).collect(),
                data: dir.path().join("etcd"),
                _dir: dir,
            });
        }
        for m in &mut members {
            m.spawn("new")?;
        }
        if answers(&endpoints(&members), Duration::from_secs(30)) {
            return Ok(members);
        }
        // A port taken between choosing and binding: try others.
    }
    bail!("etcd did not start on loopback")
}

/// The members' client URLs.
pub fn endpoints(members: &[EtcdMember]) -> Vec<String> {
    members.iter().map(|m| m.client_url.clone()).collect()
}

/// `etcd://host:port,…/prefix` for `--store`.
pub fn store_url(members: &[EtcdMember], prefix: &str) -> String {
    let hosts: Vec<&str> = members
        .iter()
        .map(|m| m.client_url.trim_start_matches("http://"))
        .collect();
    format!("etcd://{}/{prefix}", hosts.join(","))
}

/// Whether the cluster answers a request through its leader within `within`.
pub fn answers(endpoints: &[String], within: Duration) -> bool {
    let deadline = Instant::now() + within;
    let options = crate::store::etcd::EtcdOptions::new(endpoints.to_vec());
    while Instant::now() < deadline {
        if crate::store::etcd::EtcdBackend::connect(&options).is_ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// A `firl serve` child process on 127.0.0.1 (its port read from its log), killed when
/// dropped.
pub struct Replica {
    child: Child,
    pub addr: String,
}

impl Replica {
    /// `binary serve --listen 127.0.0.1:0 extra… --data-dir dir`.
    pub fn start(binary: &Path, dir: &Path, extra: &[&str]) -> Result<Replica> {
        let mut child = Command::new(binary)
            .args(["serve", "--listen", "127.0.0.1:0"])
            .args(extra)
            .arg("--data-dir")
            .arg(dir)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        let stderr = child.stderr.take().expect("piped stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        let mut saved = std::fs::File::create(dir.join("serve.log")).ok();
        // Reads the log until the server says where it listens, then keeps draining it (into
        // serve.log beside its data) so the server never blocks on a full pipe.
        std::thread::spawn(move || {
            use std::io::Write;
            let mut waiting = Some(tx);
            let mut log = Vec::new();
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if let Some(f) = &mut saved {
                    let _ = writeln!(f, "{line}");
                }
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
            Ok(Err(log)) => {
                let _ = child.kill();
                bail!("firl serve ended before serving:\n{log}")
            }
            Err(e) => {
                let _ = child.kill();
                bail!("firl serve did not say where it listens: {e}")
            }
        };
        Ok(Replica { child, addr })
    }

    /// The child's process id (its memory is read from /proc).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGTERM (a clean shutdown, which firl bounds); waits until it is gone.
    pub fn terminate(&mut self) -> Result<()> {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()?;
        if !status.success() {
            bail!("kill -TERM {} failed", self.child.id());
        }
        self.child.wait()?;
        Ok(())
    }

    /// SIGKILL (a crash); waits until it is gone and returns how it ended.
    pub fn kill(&mut self) -> Option<std::process::ExitStatus> {
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        // A reaped child ignores this.
        self.kill();
    }
}
