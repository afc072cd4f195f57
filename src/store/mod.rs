//! The service's storage: typed operations over a key-value backend ([`backend`]: sled 0.34
//! embedded, or etcd shared by replicas; named nowhere outside this module), plus
//! content-addressed blobs for anything large (sled amplifies values above ~128 KiB badly).
//!
//! Callers use typed operations (`skill_version`, `put_task`, `demos`, `job`, ...) that take
//! and return the service's records; the trees stay private. Trees: `skills` (name → head),
//! `versions` (name 0x00 version:u32 BE → skill version), `tasks` (name → task), `demos`
//! (task 0x00 id:u64 BE → demonstration), `controllers` (task 0x00 version:u32 BE →
//! controller), `jobs` (id:u64 BE → job), `outcomes` (task 0x00 version:u32 BE → episode
//! counts), `meta` (schema version, id counters). Every record is JSON with a `v` format
//! marker, decoded through the frozen types of [`records`]. Two index trees remember recent
//! episode ids (`outcomes.rs`).
//!
//! Durability: the mutating operations write; callers acknowledge a mutation only after
//! [`Store::durable`] (`flush_async`, then the witness) completed, so an acknowledged write
//! survives a crash, and a database that loses one anyway is refused at open ([`witness`]).
//! On etcd a write is durable once etcd answers it (a quorum has it on disk).

pub mod backend;
pub mod backup;
pub mod blobs;
mod demos;
pub mod etcd;
mod fits;
pub mod keys;
mod kv;
pub mod migrate;
mod outcomes;
pub mod raw;
pub mod records;
mod skills;
mod tasks;
pub mod transfer;
pub mod witness;

pub use blobs::BlobStore;
pub use etcd::Change;
pub use fits::JobClaim;
pub use kv::StoreError;
pub use records::{DecodeError, Kind, Record};

use anyhow::{Context, Result, bail};
use backend::{Backend, SledBackend, Tree};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Where a shared library keeps its session keys.
pub(super) const SESSION_KEYS: &[u8] = b"session_keys";

/// Values above this size go to the blob store.
pub const INLINE_LIMIT: usize = 64 * 1024;

/// How many `flush_async` calls may wait at once, process-wide (see [`Store::durable`]):
/// fewer than sled's 7 idle IO workers.
const FLUSHES_AT_ONCE: usize = 4;
static FLUSHES: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(FLUSHES_AT_ONCE);

#[derive(Clone)]
pub struct Store {
    backend: Backend,
    pub blobs: BlobStore,
    dir: PathBuf,
    /// `None` for a store opened to be checked (`open_existing`), which writes nothing.
    witness: Option<Arc<witness::Witness>>,
    /// Labels of what was written since the last `durable` call, for the witness.
    written: Arc<Mutex<Vec<String>>>,
    /// See [`Store::lock_tasks`].
    task_lock: Arc<Mutex<()>>,
}

/// The task lock (see [`Store::lock_tasks`]); released when dropped.
pub struct TaskLock<'a> {
    // Dropped in order: the replicas' lock first, then this process's.
    _shared: Option<etcd::TaskLock>,
    _local: std::sync::MutexGuard<'a, ()>,
}

/// A stored record read back for a check (`firl admin verify`): its key and what it decodes to.
pub struct Audited<T> {
    pub key: Vec<u8>,
    /// The key as people read it (`keys::label`).
    pub label: String,
    pub record: Result<T, DecodeError>,
}

impl Store {
    /// Opens (creating if needed) the database under `dir`, applying pending migrations.
    /// Refuses a database that lost acknowledged writes (see [`witness::check`]).
    pub fn open(dir: &Path) -> Result<Store> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating data directory {}", dir.display()))?;
        let existed = dir.join("db").exists();
        let (db, blobs) = Self::open_parts(dir)?;
        let count = acknowledged_count(&db)?;
        witness::check(dir, existed, count)?;
        migrate::run(&db, &blobs)?;
        let mut store = Self::with_trees(db, blobs, dir)?;
        store.witness = Some(Arc::new(witness::Witness::open(dir, count)?));
        Ok(store)
    }

    /// Records the database as it is now as everything acknowledged (`firl admin
    /// accept-database`, after a loss was reported and the operator chose to go on).
    pub fn accept(dir: &Path) -> Result<u64> {
        if !dir.join("db").is_dir() {
            bail!("{} holds no firl database (no db/ inside)", dir.display());
        }
        let (db, _) = Self::open_parts(dir)?;
        let count = acknowledged_count(&db)?;
        witness::reset(dir, count, "accepted by the operator")?;
        Ok(count)
    }

    /// Opens an existing database to check it (`firl admin verify`): refuses a missing one
    /// and one at another schema version instead of creating or migrating it.
    pub fn open_existing(dir: &Path) -> Result<Store> {
        if !dir.join("db").is_dir() {
            bail!("{} holds no firl database (no db/ inside)", dir.display());
        }
        let (db, blobs) = Self::open_parts(dir)?;
        witness::check(dir, true, acknowledged_count(&db)?)?;
        let version = migrate::schema_version(&db)?;
        if version != migrate::SCHEMA_VERSION {
            bail!(
                "the database has schema version {version}, this firl binary checks version {}; `firl serve` migrates an older one",
                migrate::SCHEMA_VERSION
            );
        }
        Self::with_trees(db, blobs, dir)
    }

    /// Connects to the library in etcd (creating it at this binary's schema version when its
    /// prefix holds nothing). `dir` keeps what stays per replica (the session keys).
    pub fn open_etcd(dir: &Path, options: &etcd::EtcdOptions) -> Result<Store> {
        Self::open_etcd_at(dir, options, true, etcd::EtcdBackend::connect)
    }

    /// [`Store::open_etcd_existing`] without a session lease, so it opens a full etcd too (a
    /// lease grant is a write): for the admin commands, which read (`verify`, `backup`) or
    /// compare-and-swap one key (`rotate-session-key`) and take no lock or claim.
    pub fn open_etcd_to_inspect(dir: &Path, options: &etcd::EtcdOptions) -> Result<Store> {
        Self::open_etcd_at(dir, options, false, etcd::EtcdBackend::connect_to_inspect)
    }

    /// Connects to an existing library in etcd to check or copy it (`firl admin verify`,
    /// `backup`): refuses a prefix that holds none instead of creating one.
    pub fn open_etcd_existing(dir: &Path, options: &etcd::EtcdOptions) -> Result<Store> {
        Self::open_etcd_at(dir, options, false, etcd::EtcdBackend::connect)
    }

    fn open_etcd_at(
        dir: &Path,
        options: &etcd::EtcdOptions,
        create: bool,
        connect: fn(&etcd::EtcdOptions) -> Result<etcd::EtcdBackend>,
    ) -> Result<Store> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating data directory {}", dir.display()))?;
        let backend = connect(options)?;
        let blobs = match &options.blobs_dir {
            Some(shared) => BlobStore::open(shared)?,
            None => BlobStore::in_etcd(backend.clone()),
        };
        let store = Store {
            backend: Backend::Etcd(backend.clone()),
            blobs,
            dir: dir.to_path_buf(),
            witness: None,
            written: Arc::default(),
            task_lock: Arc::default(),
        };
        let mut version = store.schema_version()?;
        if version == 0 && !create {
            bail!(
                "etcd prefix {:?} holds no firl library{}",
                options.prefix,
                if backend.is_library_empty()? {
                    ""
                } else {
                    " (its keys have no schema version: a migration cut short, or not firl's)"
                }
            );
        }
        if version == 0 && !backend.is_library_empty()? {
            // Another replica starting at the same moment may have created it meanwhile.
            version = store.schema_version()?;
        }
        if version == 0 {
            if !backend.is_library_empty()? {
                bail!(
                    "etcd prefix {:?} holds keys but no firl schema version: it is not a firl library (choose another prefix)",
                    options.prefix
                );
            }
            let created = store.backend.compare_and_swap(
                Tree::Meta,
                migrate::VERSION_KEY,
                None,
                Some(migrate::SCHEMA_VERSION.to_be_bytes().to_vec()),
            )?;
            if created {
                tracing::info!(prefix = %options.prefix, version = migrate::SCHEMA_VERSION, "created a new library in etcd");
            }
        } else if version != migrate::SCHEMA_VERSION {
            bail!(
                "the library in etcd has schema version {version}, this firl binary serves version {}: {}",
                migrate::SCHEMA_VERSION,
                if version > migrate::SCHEMA_VERSION {
                    "upgrade firl"
                } else {
                    "an older library migrates on sled (`firl serve` on a backup restored to a directory), then `firl admin migrate` copies it over"
                }
            );
        }
        if create {
            // A library that serves campaigns at once: its first canary report may need a
            // decision.
            backend.wait_for_a_leader(std::time::Duration::from_secs(2));
        }
        Ok(store)
    }

    /// Whether this store lives in etcd (shared by replicas) rather than in this process.
    pub fn is_shared(&self) -> bool {
        matches!(self.backend, Backend::Etcd(_))
    }

    /// Every change to the library made after this returns, by any replica, when the
    /// library is shared (etcd); `None` on sled, where this process makes every change itself.
    pub fn watch(&self) -> Result<Option<tokio::sync::mpsc::UnboundedReceiver<Change>>> {
        match &self.backend {
            Backend::Sled(_) => Ok(None),
            Backend::Etcd(e) => Ok(Some(e.watch().context("watching the shared library")?)),
        }
    }

    /// Whether this process makes the library's rollout decisions (promotions and rollbacks
    /// by the canary rule): always on sled; on etcd while it is the elected leader.
    pub fn leads_rollouts(&self) -> bool {
        self.leadership().is_none_or(|l| l.leads())
    }

    /// Leaves a shared library (a replica shutting down): its session lease is revoked, so
    /// its leadership, claims and locks pass to other replicas at once. Nothing on sled.
    pub fn leave(&self) {
        if let Backend::Etcd(e) = &self.backend {
            e.leave();
        }
    }

    /// The rollout leadership of a shared library (`None` on sled: one process decides).
    pub fn leadership(&self) -> Option<etcd::Leadership> {
        match &self.backend {
            Backend::Sled(_) => None,
            Backend::Etcd(e) => Some(e.leadership()),
        }
    }

    /// Whether the backend answers (health): sled always does; etcd when its leader does.
    pub fn reachable(&self) -> bool {
        match &self.backend {
            Backend::Sled(_) => true,
            Backend::Etcd(e) => e.reachable(),
        }
    }

    fn open_parts(dir: &Path) -> Result<(sled::Db, BlobStore)> {
        let db = SledBackend::open_db(dir)?;
        Ok((db, BlobStore::open(&dir.join("blobs"))?))
    }

    fn with_trees(db: sled::Db, blobs: BlobStore, dir: &Path) -> Result<Store> {
        Ok(Store {
            backend: Backend::Sled(SledBackend::new(db)?),
            blobs,
            dir: dir.to_path_buf(),
            witness: None,
            written: Arc::default(),
            task_lock: Arc::default(),
        })
    }

    /// The lock that serialises the library's read-modify-writes of task records, skill heads
    /// and controller-version allocation: held while one reads, decides and writes. Within
    /// this process always; on etcd also across every replica (etcd's lock service, bound to
    /// this process's lease, so a dead replica's lock expires).
    pub fn lock_tasks(&self) -> Result<TaskLock<'_>> {
        let local = etcd::off_the_workers(|| self.task_lock.lock()).expect("task lock");
        let shared = match &self.backend {
            Backend::Sled(_) => None,
            Backend::Etcd(e) => Some(e.lock_tasks()?),
        };
        Ok(TaskLock {
            _shared: shared,
            _local: local,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Waits until everything written so far is on disk (concurrent writers share flushes).
    pub async fn durable(&self) -> Result<()> {
        // sled 0.34 runs each flush_async on its process-wide IO pool, which keeps 7 idle
        // workers and adds one only when more than 7 tasks queue: with 7 flushes waiting for
        // a buffer to become stable, the task that writes it waits behind them forever (seen
        // under concurrent reports in the test suite: every worker parked in make_stable).
        // At most FLUSHES_AT_ONCE flushes wait at a time, so a worker is always free.
        let _turn = FLUSHES.acquire().await.context("flushing the database")?;
        let labels = std::mem::take(&mut *self.written.lock().expect("written lock"));
        if self.is_shared() {
            // etcd answered each write once a quorum had it on disk.
            return Ok(());
        }
        // Counted after the writes it acknowledges, flushed with them, then witnessed.
        let count = self.backend.increment(Tree::Meta, witness::COUNT_KEY)?;
        self.backend
            .flush()
            .await
            .context("flushing the database")?;
        if let Some(witness) = &self.witness {
            let witness = witness.clone();
            let labels = witness::summarize(labels);
            tokio::task::spawn_blocking(move || witness.record(count, &labels))
                .await
                .context("recording the acknowledgement")??;
        }
        Ok(())
    }

    pub fn flush_blocking(&self) -> Result<()> {
        self.backend
            .flush_blocking()
            .context("flushing the database")?;
        Ok(())
    }

    /// Notes what was written, for the witness line of the next [`Store::durable`].
    fn note(&self, kind: Kind, key: &[u8]) {
        let mut written = self.written.lock().expect("written lock");
        if written.len() < 64 {
            written.push(format!("{} {}", kind.tree(), keys::label(kind, key)));
        }
    }

    /// Writes `record` under its key (durable after [`Store::durable`]).
    fn put<T: Record>(&self, record: &T) -> Result<()> {
        self.note(T::KIND, &record.key());
        self.backend.insert(
            Tree::of(T::KIND),
            &record.key(),
            records::encode_checked(record)?,
        )
    }

    fn get<T: Record>(&self, key: &[u8]) -> Result<Option<T>> {
        match self.backend.get(Tree::of(T::KIND), key)? {
            Some(bytes) => Ok(Some(T::decode(key, &bytes)?)),
            None => Ok(None),
        }
    }

    /// Every record of `T`'s kind under `prefix`, in key order.
    fn scan<T: Record>(&self, prefix: &[u8]) -> Result<Vec<T>> {
        self.backend
            .scan_prefix(Tree::of(T::KIND), prefix)
            .map(|kv| {
                let (k, v) = kv?;
                Ok(T::decode(&k, &v)?)
            })
            .collect()
    }

    /// The first record of `T`'s kind under `prefix` in key order, decoding no other.
    fn scan_first<T: Record>(&self, prefix: &[u8]) -> Result<Option<T>> {
        self.backend
            .scan_prefix(Tree::of(T::KIND), prefix)
            .next()
            .map(|kv| {
                let (k, v) = kv?;
                Ok(T::decode(&k, &v)?)
            })
            .transpose()
    }

    /// Every stored record of `T`'s kind in key order, each decoded on its own, so one that
    /// does not decode is reported beside the others (`firl admin verify`).
    pub fn audit<T: Record>(&self) -> Result<Vec<Audited<T>>> {
        self.backend
            .iter(Tree::of(T::KIND))
            .map(|kv| {
                let (k, v) = kv?;
                Ok(Audited {
                    label: keys::label(T::KIND, &k),
                    record: T::decode(&k, &v),
                    key: k,
                })
            })
            .collect()
    }

    /// The names of the trees as the backend holds them, sorted (sled's own default tree
    /// included): what a check or a test lists.
    pub fn tree_names(&self) -> Vec<String> {
        self.backend
            .tree_names()
            .iter()
            .map(|n| String::from_utf8_lossy(n).into_owned())
            .collect()
    }

    /// Every entry of the tree called `name` as stored, in key order (values resolved: an
    /// etcd value kept as a blob reads back as its bytes).
    pub fn tree_entries(&self, name: &str) -> Result<Vec<backend::Entry>> {
        self.backend.entries_of(name.as_bytes())
    }

    /// The session keys of a shared library (`meta/session_keys`; etcd only: on sled they
    /// are a file of the data directory).
    pub fn shared_session_keys(&self) -> Result<Option<Vec<u8>>> {
        self.backend.get(Tree::Meta, SESSION_KEYS)
    }

    /// Stores the shared library's session keys unless some are stored; returns whether
    /// these were.
    pub fn create_shared_session_keys(&self, text: Vec<u8>) -> Result<bool> {
        self.backend
            .compare_and_swap(Tree::Meta, SESSION_KEYS, None, Some(text))
    }

    /// Replaces the shared library's session keys if they are still `old` (a rotation);
    /// returns whether they were. Every replica's watch sees the change.
    pub fn replace_shared_session_keys(&self, old: &[u8], new: Vec<u8>) -> Result<bool> {
        self.backend
            .compare_and_swap(Tree::Meta, SESSION_KEYS, Some(old), Some(new))
    }

    /// Whether a change a watch reported is to the shared session keys.
    pub fn is_session_keys_change(change: &Change) -> bool {
        matches!(change, Change::Key { tree: Tree::Meta, key } if key == SESSION_KEYS)
    }

    /// A monotonically increasing counter in `meta` (job ids, demonstration ids).
    fn next_id(&self, name: &str) -> Result<u64> {
        self.backend
            .increment(Tree::Meta, format!("counter.{name}").as_bytes())
    }

    /// What sled's files take on disk (the `db/` directory; blobs not included).
    pub fn db_bytes_on_disk(&self) -> Result<u64> {
        self.backend.bytes_on_disk()
    }

    pub fn schema_version(&self) -> Result<u32> {
        match self.backend.get(Tree::Meta, migrate::VERSION_KEY)? {
            Some(b) => Ok(u32::from_be_bytes(
                b.as_slice().try_into().context("schema_version width")?,
            )),
            None => Ok(0),
        }
    }
}

/// How many `durable` calls the database has counted (`meta/acknowledged_writes`).
fn acknowledged_count(db: &sled::Db) -> Result<u64> {
    let meta = db.open_tree("meta")?;
    Ok(match meta.get(witness::COUNT_KEY)? {
        Some(b) => u64::from_be_bytes(b.as_ref().try_into().context("acknowledged_writes width")?),
        None => 0,
    })
}
