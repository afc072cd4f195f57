//! etcd for the tests: Debian's `etcd-server` binary started on loopback with its data in a
//! temp dir. One member is shared by the test binary (each test takes a fresh key prefix,
//! so tests never see each other's libraries); fault tests start members of their own.
//!
//! The binary: `FIRL_ETCD` when set (.ci/run sets it), else `etcd` on PATH, else the one
//! extracted under target/etcd-server (fetched there with `apt-get download etcd-server`
//! when missing, as .ci/run does; nothing is installed system-wide).

use firl::store::Store;
use firl::store::etcd::EtcdOptions;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

fn etcd_binary() -> PathBuf {
    static FOUND: OnceLock<PathBuf> = OnceLock::new();
    FOUND.get_or_init(find_or_fetch).clone()
}

fn find_or_fetch() -> PathBuf {
    if let Ok(p) = std::env::var("FIRL_ETCD") {
        return PathBuf::from(p);
    }
    if let Ok(out) = Command::new("sh").args(["-c", "command -v etcd"]).output()
        && out.status.success()
    {
        return PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    }
    let cache = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/etcd-server");
    let binary = cache.join("usr/bin/etcd");
    if !binary.exists() {
        std::fs::create_dir_all(&cache).unwrap();
        let fetched = Command::new("sh")
            .current_dir(&cache)
            .args([
                "-c",
                "apt-get download etcd-server >/dev/null && dpkg-deb -x etcd-server_*.deb .",
            ])
            .status();
        assert!(
            fetched.is_ok_and(|s| s.success()) && binary.exists(),
            "etcd is not available: the etcd tests run Debian's etcd-server on loopback \
             (set FIRL_ETCD to an etcd 3.4+ binary, or run .ci/run, which fetches it)"
        );
    }
    binary
}

/// A free loopback port (bound and released; etcd binds it a moment later).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One etcd member of a cluster of its own, killed when dropped.
pub struct Member {
    child: Option<Child>,
    pub name: String,
    pub client_url: String,
    peer_url: String,
    /// `name=peer_url,…` of the whole cluster.
    cluster: String,
    /// Flags beyond the harness's own (a quota, request limits).
    extra: Vec<String>,
    data: PathBuf,
    _dir: tempfile::TempDir,
}

fn scratch() -> tempfile::TempDir {
    // etcd fsyncs every write: tmpfs keeps the tests' 2 cores from waiting on a disk.
    match Path::new("/dev/shm").is_dir() {
        true => tempfile::tempdir_in("/dev/shm").unwrap(),
        false => tempfile::tempdir().unwrap(),
    }
}

impl Member {
    fn spawn(&mut self, state: &str) {
        let mut cmd = Command::new(etcd_binary());
        cmd.args(["--name", &self.name])
            .arg("--data-dir")
            .arg(&self.data)
            .args(["--listen-client-urls", &self.client_url])
            .args(["--advertise-client-urls", &self.client_url])
            .args(["--listen-peer-urls", &self.peer_url])
            .args(["--initial-advertise-peer-urls", &self.peer_url])
            .args(["--initial-cluster", &self.cluster])
            .args(["--initial-cluster-state", state])
            .args(["--initial-cluster-token", "firl-test"])
            .args(["--logger", "zap", "--log-level", "error"])
            .args(["--auto-compaction-mode", "revision"])
            .args(["--auto-compaction-retention", "1000"])
            .args(&self.extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        self.child = Some(cmd.spawn().expect("starting etcd"));
    }

    /// SIGKILL (a crash).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Member {
    /// Starts the member again on its data (after [`Member::kill`]).
    pub fn restart(&mut self) {
        self.kill();
        self.spawn("existing");
    }
}

impl Drop for Member {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A cluster of `n` members on loopback, answering before this returns.
pub fn cluster(n: usize) -> Vec<Member> {
    cluster_with(n, &[])
}

/// [`cluster`] with `extra` flags for every member.
pub fn cluster_with(n: usize, extra: &[&str]) -> Vec<Member> {
    for _attempt in 0..3 {
        let ports: Vec<(u16, u16)> = (0..n).map(|_| (free_port(), free_port())).collect();
        let cluster = ports
            .iter()
            .enumerate()
            .map(|(i, (_, p))| format!("m{i}=http://127.0.0.1:{p}"))
            .collect::<Vec<_>>()
            .join(",");
        let mut members: Vec<Member> = ports
            .iter()
            .enumerate()
            .map(|(i, (c, p))| {
                let dir = scratch();
                Member {
                    child: None,
                    name: format!("m{i}"),
                    client_url: format!("http://127.0.0.1:{c}"),
                    peer_url: format!("http://127.0.0.1:{p}"),
                    cluster: cluster.clone(),
                    extra: extra.iter().map(|a| a.to_string()).collect(),
                    data: dir.path().join("etcd"),
                    _dir: dir,
                }
            })
            .collect();
        for m in &mut members {
            m.spawn("new");
        }
        let endpoints: Vec<String> = members.iter().map(|m| m.client_url.clone()).collect();
        if answers(&endpoints, Duration::from_secs(30)) {
            return members;
        }
        // A port taken between choosing and binding: try others.
    }
    panic!("etcd did not start on loopback");
}

/// Whether the cluster answers a request through its leader within `within`.
pub fn answers(endpoints: &[String], within: Duration) -> bool {
    let deadline = Instant::now() + within;
    let options = EtcdOptions::new(endpoints.to_vec());
    while Instant::now() < deadline {
        if firl::store::etcd::EtcdBackend::connect(&options).is_ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// The test binary's shared member. Started from a thread that lives as long as the process
/// (the member's parent-death signal follows its starting thread), and killed with it.
fn shared_endpoint() -> &'static str {
    static ENDPOINT: OnceLock<String> = OnceLock::new();
    ENDPOINT.get_or_init(|| {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let members = cluster(1);
            tx.send(members[0].client_url.clone()).unwrap();
            // Held (never dropped) until the process exits.
            loop {
                std::thread::park();
            }
        });
        rx.recv().expect("the shared etcd started")
    })
}

/// Options for a library of its own on the shared member (a fresh prefix per call).
pub fn fresh_library() -> EtcdOptions {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let mut options = EtcdOptions::new(vec![shared_endpoint().to_string()]);
    options.prefix = format!(
        "test-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    options
}

/// Which backend a conformance test runs on.
#[derive(Clone, Copy, Debug)]
pub enum Backend {
    Sled,
    Etcd,
}

/// Where one test's library lives: a temp dir (sled, or etcd's per-replica state) and, on
/// etcd, its prefix on the shared member. Opening it again is a restart.
pub struct Place {
    pub dir: tempfile::TempDir,
    pub etcd: Option<EtcdOptions>,
}

impl Place {
    pub fn new(backend: Backend) -> Place {
        Place {
            dir: tempfile::tempdir().unwrap(),
            etcd: match backend {
                Backend::Sled => None,
                Backend::Etcd => Some(fresh_library()),
            },
        }
    }

    pub fn open(&self) -> anyhow::Result<Store> {
        match &self.etcd {
            Some(o) => Store::open_etcd(self.dir.path(), o),
            None => Store::open(self.dir.path()),
        }
    }

    /// [`Place::serve_config`] without the built-in pool.
    pub fn serve_config_no_seed(&self) -> firl::server::ServeConfig {
        firl::server::ServeConfig {
            seed_builtin_skills: false,
            ..self.serve_config()
        }
    }

    /// A server config on this library (see `service::config`).
    pub fn serve_config(&self) -> firl::server::ServeConfig {
        firl::server::ServeConfig {
            etcd: self.etcd.clone(),
            ..super::service::config(self.dir.path())
        }
    }
}
