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
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

pub fn etcd_binary() -> PathBuf {
    static FOUND: OnceLock<PathBuf> = OnceLock::new();
    FOUND.get_or_init(find_or_fetch).clone()
}

fn find_or_fetch() -> PathBuf {
    // FIRL_ETCD, else etcd on PATH: what `firl bench cluster` finds too.
    if let Ok(found) = firl::bench::local_cluster::etcd_binary() {
        return found;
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

pub use firl::bench::local_cluster::EtcdMember as Member;

/// A cluster of `n` members on loopback, answering before this returns.
pub fn cluster(n: usize) -> Vec<Member> {
    cluster_with(n, &[])
}

/// [`cluster`] with `extra` flags for every member.
pub fn cluster_with(n: usize, extra: &[&str]) -> Vec<Member> {
    firl::bench::local_cluster::etcd_cluster(&etcd_binary(), n, extra).expect("etcd starts")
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

/// A task record as the store holds it, with `description` and `pool` and defaults for the
/// rest (store-level tests that need a record, not a fitted task).
pub fn task_record(
    name: &str,
    description: String,
    pool: Vec<firl::records::SkillRefRecord>,
) -> firl::records::TaskRecord {
    let now = firl::records::now_ms();
    firl::records::TaskRecord {
        name: name.into(),
        description,
        pool,
        input: firl::learn::firl::InputChoice::Minimal,
        options: Default::default(),
        auto_refit: false,
        controller_version: 0,
        created_ms: now,
        updated_ms: now,
        notices: Vec::new(),
        rollout: Default::default(),
        rollout_state: Default::default(),
        learn_from_corrections: false,
    }
}
