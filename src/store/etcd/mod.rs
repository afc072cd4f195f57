//! etcd v3 as the store's backend, for replicas that share one library: the same trees and
//! keys as sled under `<prefix>/<tree>/`, the same operations with the same meaning (one
//! transaction per multi-key write, compare-and-swap, counters that never repeat), and blobs
//! as chunks in etcd or in a shared directory ([`blobs`]).
//!
//! The typed operations are synchronous (they run on sled in microseconds), so this backend
//! owns a small tokio runtime of its own and each call waits for its request there: callers
//! on any runtime (or none) may use it, and a caller's runtime is never re-entered.
//!
//! A write is acknowledged by etcd once a quorum has it in its write-ahead log on disk, so
//! there is nothing to flush and no witness: etcd's raft log is the durability record.
//! Values above [`INLINE_VALUE_MAX`] (a large controller's layers) are stored as a blob and
//! the key holds an envelope naming it; reads resolve it, so callers see the record's bytes.

pub mod blobs;
mod call;
mod election;
mod lock;
mod options;
mod scan;
mod tx;
mod watch;

pub use election::Leadership;
pub use lock::{JobClaim, TaskLock};
pub use options::{EtcdLimits, EtcdOptions, EtcdTls};
pub use scan::Scan;
pub use tx::EtcdTx;

pub(crate) use call::off_the_workers;
use call::wait_on;
pub use watch::Change;

use super::kv::{Entry, Tree};
use anyhow::{Context, Result, bail};
use etcd_client::{Client, Compare, CompareOp, GetOptions, SortOrder, SortTarget, Txn, TxnOp};
use std::sync::Arc;

/// Values larger than this go to a blob and the key holds an envelope (etcd refuses requests
/// above `--max-request-bytes`, 1.5 MiB by default, and large values slow every range read).
pub const INLINE_VALUE_MAX: usize = 512 * 1024;

/// The envelope's first bytes: no JSON record starts with NUL, and the meta values (counters,
/// the schema version) are 4 or 8 bytes long, shorter than an envelope.
const ENVELOPE_MAGIC: &[u8] = b"\0firl-value\0";

/// The store's etcd connection (cheap to clone: every clone shares it).
#[derive(Clone)]
pub struct EtcdBackend {
    inner: Arc<Inner>,
}

struct Inner {
    client: Client,
    /// `<prefix>/`, the root every key of this library lives under.
    root: Vec<u8>,
    limits: EtcdLimits,
    /// The runtime the client's connections live on; `None` only while dropping.
    runtime: Option<tokio::runtime::Runtime>,
    /// The session lease this process holds locks and fit claims with (kept alive in the
    /// background; it ends when the process does, freeing what it held).
    lease: lock::LeaseId,
    /// The jobs this process holds claims on, with the lease each was claimed under: what
    /// a fitted controller's write is fenced by.
    claims: std::sync::Mutex<std::collections::HashMap<u64, i64>>,
    /// The rollout leadership campaign, once started ([`EtcdBackend::leadership`]).
    leadership: std::sync::Mutex<Option<Leadership>>,
    /// Set by [`EtcdBackend::leave`]: the lease is not renewed, nor campaigned with.
    left: Arc<std::sync::atomic::AtomicBool>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        // A runtime may not be dropped inside another one (the last Store clone can go from
        // an async task), so it is shut down without waiting.
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_background();
        }
    }
}

/// The largest reply firl decodes: a scan page of inline values (64 × 512 KiB) with room to
/// spare; tonic's default of 4 MiB would refuse such a page (and, on a watch, refuse it again
/// at every reconnect).
pub(crate) const MAX_REPLY_BYTES: usize = 64 * 1024 * 1024;

/// The KV service with [`MAX_REPLY_BYTES`] as its reply limit.
fn kv(client: &Client) -> etcd_client::KvClient {
    client
        .kv_client()
        .max_decoding_message_size(MAX_REPLY_BYTES)
}

/// The smallest key greater than every key starting with `prefix` (etcd's range end).
pub(crate) fn prefix_end(prefix: &[u8]) -> Vec<u8> {
    let mut end = prefix.to_vec();
    while let Some(last) = end.pop() {
        if last < 0xff {
            end.push(last + 1);
            return end;
        }
    }
    // Every byte was 0xff: "\0" means "to the end of the keyspace" in etcd.
    vec![0]
}

/// The lease id of a backend that holds none (etcd never grants lease 0).
const NO_LEASE: i64 = 0;

impl EtcdBackend {
    /// The session lease locks, claims and leadership are held under.
    fn session_lease(&self) -> Result<i64> {
        match self.inner.lease.load(std::sync::atomic::Ordering::SeqCst) {
            NO_LEASE => bail!(
                "this etcd store was opened to inspect the library (no session lease): it takes no task lock, fit claim or leadership"
            ),
            id => Ok(id),
        }
    }

    /// Connects to the cluster, checks it answers, and takes a session lease.
    pub fn connect(options: &EtcdOptions) -> Result<EtcdBackend> {
        Self::connect_with(options, true)
    }

    /// Connects without a session lease, to inspect a library (`firl admin verify`, `backup`,
    /// `rotate-session-key`): granting one is a write, which a full etcd refuses. Such a
    /// backend takes no task lock, fit claim or leadership.
    pub fn connect_to_inspect(options: &EtcdOptions) -> Result<EtcdBackend> {
        Self::connect_with(options, false)
    }

    fn connect_with(options: &EtcdOptions, with_lease: bool) -> Result<EtcdBackend> {
        options.check()?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("firl-etcd")
            .enable_all()
            .build()
            .context("starting the etcd client's runtime")?;
        let connect = options.connect_options()?;
        let endpoints = options.endpoints.clone();
        let connected = wait_on(&runtime, async move {
            let mut client = Client::connect(endpoints, Some(connect)).await?;
            // A request that must reach the leader: connecting alone proves nothing.
            client.status().await?;
            let lease = match with_lease {
                true => client.lease_grant(lock::LEASE_TTL_S, None).await?.id(),
                false => NO_LEASE,
            };
            Ok((client, lease))
        });
        let (client, lease) = match connected {
            Ok(c) => c,
            Err(e) => {
                // Dropping a runtime may block, which an async caller's thread must not.
                runtime.shutdown_background();
                // etcd closes a TLS connection it refuses without saying why.
                let hint = if options.tls.is_some() {
                    " (with [etcd.tls]: check that ca signed the members' certificates and that cert and key are a client certificate they trust)"
                } else {
                    ""
                };
                return Err(e.context(format!(
                    "connecting to etcd at {}{hint}",
                    options.endpoints.join(",")
                )));
            }
        };
        let backend = EtcdBackend {
            inner: Arc::new(Inner {
                client,
                root: format!("{}/", options.prefix).into_bytes(),
                limits: options.limits.clone(),
                runtime: Some(runtime),
                lease: std::sync::Arc::new(std::sync::atomic::AtomicI64::new(lease)),
                claims: std::sync::Mutex::default(),
                leadership: std::sync::Mutex::default(),
                left: Arc::default(),
            }),
        };
        if with_lease {
            lock::keep_lease_alive(&backend);
        }
        Ok(backend)
    }

    fn runtime(&self) -> &tokio::runtime::Runtime {
        self.inner
            .runtime
            .as_ref()
            .expect("runtime lives until drop")
    }

    pub fn limits(&self) -> &EtcdLimits {
        &self.inner.limits
    }

    fn client(&self) -> Client {
        self.inner.client.clone()
    }

    /// The full etcd key of `key` in `tree`.
    fn key(&self, tree: Tree, key: &[u8]) -> Vec<u8> {
        let mut full = self.tree_root(tree);
        full.extend_from_slice(key);
        full
    }

    /// `<prefix>/<tree>/`.
    fn tree_root(&self, tree: Tree) -> Vec<u8> {
        self.under(&format!("{}/", tree.name()))
    }

    /// `<prefix>/<rest>`.
    fn under(&self, rest: &str) -> Vec<u8> {
        let mut full = self.inner.root.clone();
        full.extend_from_slice(rest.as_bytes());
        full
    }

    /// A value as stored: itself, or an envelope naming the blob that holds it.
    fn stored(&self, value: Vec<u8>) -> Result<Vec<u8>> {
        if value.len() <= INLINE_VALUE_MAX {
            return Ok(value);
        }
        let digest = blobs::put(self, &value)?;
        Ok(envelope(&digest))
    }

    /// What a stored value stands for (an envelope resolved through its blob).
    fn resolve(&self, stored: Vec<u8>) -> Result<Vec<u8>> {
        match enveloped_digest(&stored) {
            Some(digest) => blobs::get(self, &digest),
            None => Ok(stored),
        }
    }

    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>> {
        let full = self.key(tree, key);
        let mut kvs = self.call(|mut c| {
            let full = full.clone();
            async move { Ok(c.get(full, None).await?.take_kvs()) }
        })?;
        match kvs.pop() {
            Some(kv) => Ok(Some(self.resolve(kv.value().to_vec())?)),
            None => Ok(None),
        }
    }

    pub fn contains(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        let full = self.key(tree, key);
        self.call(|mut c| {
            let full = full.clone();
            async move {
                Ok(c.get(full, Some(GetOptions::new().with_count_only()))
                    .await?
                    .count()
                    > 0)
            }
        })
    }

    pub fn is_empty(&self, tree: Tree) -> Result<bool> {
        Ok(self.count_under(self.tree_root(tree))? == 0)
    }

    /// How many keys start with `prefix` (a full key).
    fn count_under(&self, prefix: Vec<u8>) -> Result<i64> {
        self.call(|mut c| {
            let prefix = prefix.clone();
            async move {
                let options = GetOptions::new()
                    .with_range(prefix_end(&prefix))
                    .with_count_only();
                Ok(c.get(prefix, Some(options)).await?.count())
            }
        })
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: Vec<u8>) -> Result<()> {
        let full = self.key(tree, key);
        let value = self.stored(value)?;
        self.call(|mut c| {
            let (full, value) = (full.clone(), value.clone());
            async move {
                c.put(full, value, None).await?;
                Ok(())
            }
        })
    }

    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        let full = self.key(tree, key);
        self.call(|mut c| {
            let full = full.clone();
            async move { Ok(c.delete(full, None).await?.deleted() > 0) }
        })
    }

    /// Every entry of `tree` from `start` (a key within the tree) up to `end` (exclusive;
    /// `None`: the tree's end), in key order, read page by page at one revision.
    pub fn scan(&self, tree: Tree, start: &[u8], end: Option<&[u8]>) -> Scan {
        let root = self.tree_root(tree);
        let end = match end {
            Some(e) => self.key(tree, e),
            None => prefix_end(&root),
        };
        Scan::new(self.clone(), root, self.key(tree, start), end)
    }

    pub fn scan_prefix(&self, tree: Tree, prefix: &[u8]) -> Scan {
        let end = prefix_end(&self.key(tree, prefix));
        Scan::new(
            self.clone(),
            self.tree_root(tree),
            self.key(tree, prefix),
            end,
        )
    }

    pub fn last_with_prefix(&self, tree: Tree, prefix: &[u8]) -> Result<Option<Entry>> {
        let start = self.key(tree, prefix);
        let root_len = self.tree_root(tree).len();
        let mut kvs = self.call(|mut c| {
            let start = start.clone();
            async move {
                let options = GetOptions::new()
                    .with_range(prefix_end(&start))
                    .with_sort(SortTarget::Key, SortOrder::Descend)
                    .with_limit(1);
                Ok(c.get(start, Some(options)).await?.take_kvs())
            }
        })?;
        match kvs.pop() {
            Some(kv) => Ok(Some((
                kv.key()[root_len..].to_vec(),
                self.resolve(kv.value().to_vec())?,
            ))),
            None => Ok(None),
        }
    }

    /// Writes `new` (or removes the key, `None`) if the key holds `old` (`None`: absent).
    pub fn compare_and_swap(
        &self,
        tree: Tree,
        key: &[u8],
        old: Option<&[u8]>,
        new: Option<Vec<u8>>,
    ) -> Result<bool> {
        let full = self.key(tree, key);
        let compare = match old {
            None => Compare::version(full.clone(), CompareOp::Equal, 0),
            // A large value is stored as its envelope, which its content determines.
            Some(old) => Compare::value(full.clone(), CompareOp::Equal, stored_form(old)),
        };
        let op = match new {
            Some(v) => TxnOp::put(full, self.stored(v)?, None),
            None => TxnOp::delete(full, None),
        };
        self.call(|mut c| {
            let (compare, op) = (compare.clone(), op.clone());
            async move {
                let txn = Txn::new().when([compare]).and_then([op]);
                Ok(c.txn(txn).await?.succeeded())
            }
        })
    }

    /// Adds one to the big-endian `u64` under `key` (absent: 0); returns the new value. A
    /// compare on the key's revision makes concurrent increments (other replicas) each get
    /// their own number.
    pub fn increment(&self, tree: Tree, key: &[u8]) -> Result<u64> {
        let full = self.key(tree, key);
        loop {
            let read = full.clone();
            let kvs = self.call(|mut c| {
                let read = read.clone();
                async move { Ok(c.get(read, None).await?.take_kvs()) }
            })?;
            let (seen, n) = match kvs.first() {
                Some(kv) => (
                    kv.mod_revision(),
                    u64::from_be_bytes(kv.value().try_into().context("counter width")?),
                ),
                None => (0, 0),
            };
            let next = n + 1;
            let write = full.clone();
            let done = self.call(|mut c| {
                let write = write.clone();
                async move {
                    let txn = Txn::new()
                        .when([Compare::mod_revision(write.clone(), CompareOp::Equal, seen)])
                        .and_then([TxnOp::put(write, next.to_be_bytes().to_vec(), None)]);
                    Ok(c.txn(txn).await?.succeeded())
                }
            })?;
            if done {
                return Ok(next);
            }
        }
    }

    /// The size of etcd's database file (the whole cluster's, every library in it).
    pub fn bytes_on_disk(&self) -> Result<u64> {
        self.call(|mut c| async move { Ok(c.status().await?.db_size().max(0) as u64) })
    }

    /// Whether etcd answers a request that needs its leader (health).
    pub fn reachable(&self) -> bool {
        self.call(|mut c| async move {
            c.status().await?;
            Ok(())
        })
        .is_ok()
    }

    /// Whether no key at all lives under this library's prefix (a new library, or the
    /// target `firl admin migrate` may write into).
    pub fn is_library_empty(&self) -> Result<bool> {
        Ok(self.count_under(self.inner.root.clone())? == 0)
    }
}

fn envelope(digest: &str) -> Vec<u8> {
    let mut e = ENVELOPE_MAGIC.to_vec();
    e.extend_from_slice(digest.as_bytes());
    e
}

fn enveloped_digest(stored: &[u8]) -> Option<String> {
    (stored.len() == ENVELOPE_MAGIC.len() + 64 && stored.starts_with(ENVELOPE_MAGIC))
        .then(|| String::from_utf8_lossy(&stored[ENVELOPE_MAGIC.len()..]).into_owned())
}

/// How `value` is stored, without storing it (for compares).
fn stored_form(value: &[u8]) -> Vec<u8> {
    if value.len() <= INLINE_VALUE_MAX {
        value.to_vec()
    } else {
        envelope(&crate::policy::skill::sha256_hex(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prefix_end_is_the_first_key_past_the_prefix() {
        assert_eq!(prefix_end(b"firl/skills/"), b"firl/skills0".to_vec());
        assert_eq!(prefix_end(b"a\xff"), b"b".to_vec());
        assert_eq!(prefix_end(b"\xff\xff"), vec![0]);
    }

    #[test]
    fn an_envelope_is_recognised_and_nothing_shorter_or_unmarked_is() {
        let digest = "ab".repeat(32);
        assert_eq!(enveloped_digest(&envelope(&digest)), Some(digest.clone()));
        assert_eq!(enveloped_digest(b"{\"v\":1}"), None);
        assert_eq!(enveloped_digest(&7u64.to_be_bytes()), None);
        let big = vec![b'x'; INLINE_VALUE_MAX + 1];
        assert_eq!(
            enveloped_digest(&stored_form(&big)),
            Some(crate::policy::skill::sha256_hex(&big))
        );
        assert_eq!(stored_form(b"small"), b"small".to_vec());
    }
}
