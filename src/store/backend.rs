//! The key-value backend under the store's typed operations: named trees of ordered byte keys,
//! single-key reads and writes, compare-and-swap, counters, transactions over several trees
//! and durability. sled is the embedded default; etcd ([`super::etcd`]) is the one replicas
//! share. The typed operations in this module's siblings name only [`Backend`] and [`Tree`],
//! and both backends give each operation the same meaning.

use super::etcd::{EtcdBackend, EtcdTx};
pub use super::kv::{Entry, Tree, TxError};
use anyhow::{Context, Result, anyhow, bail};
use sled::Transactional;
use sled::transaction::{ConflictableTransactionError, TransactionError, TransactionalTree};
use std::path::Path;

/// A sled entry as owned bytes.
fn owned(kv: sled::Result<(sled::IVec, sled::IVec)>) -> Result<Entry> {
    let (k, v) = kv?;
    Ok((k.to_vec(), v.to_vec()))
}

/// The trees a transaction reads and writes, as its body sees them.
pub struct TxView<'a> {
    trees: &'a [Tree],
    inner: TxInner<'a>,
}

enum TxInner<'a> {
    Sled(&'a [TransactionalTree]),
    Etcd(&'a EtcdTx<'a>),
}

impl TxView<'_> {
    /// Refuses a tree the transaction did not name (sled needs them named up front).
    fn check(&self, tree: Tree) -> Result<usize, TxError> {
        self.trees.iter().position(|t| *t == tree).ok_or_else(|| {
            TxError::Abort(anyhow!("tree {} is not in the transaction", tree.name()))
        })
    }

    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        let i = self.check(tree)?;
        match &self.inner {
            TxInner::Sled(views) => Ok(views[i].get(key)?.map(|v| v.to_vec())),
            TxInner::Etcd(tx) => tx.get(tree, key),
        }
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: &[u8]) -> Result<(), TxError> {
        let i = self.check(tree)?;
        match &self.inner {
            TxInner::Sled(views) => {
                views[i].insert(key, value)?;
                Ok(())
            }
            TxInner::Etcd(tx) => tx.insert(tree, key, value),
        }
    }

    /// Removes `key`; returns the value it had.
    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        let i = self.check(tree)?;
        match &self.inner {
            TxInner::Sled(views) => Ok(views[i].remove(key)?.map(|v| v.to_vec())),
            TxInner::Etcd(tx) => tx.remove(tree, key),
        }
    }
}

/// An ordered run of entries.
pub type Entries<'a> = Box<dyn Iterator<Item = Result<Entry>> + 'a>;

/// The store's backend.
#[derive(Clone)]
pub enum Backend {
    Sled(SledBackend),
    Etcd(EtcdBackend),
}

/// sled 0.34: one database, one sled tree per [`Tree`].
#[derive(Clone)]
pub struct SledBackend {
    db: sled::Db,
    trees: Vec<sled::Tree>,
}

impl SledBackend {
    /// Opens (creating if needed) the sled database in `dir/db`, naming the likely cause of a
    /// failure: another process holding it, or damage.
    pub fn open_db(dir: &Path) -> Result<sled::Db> {
        let held = |e: &sled::Error| matches!(e, sled::Error::Io(io) if io.to_string().contains("could not acquire lock"));
        // sled may panic on a damaged log instead of returning an error.
        let open = || {
            std::panic::catch_unwind(|| sled::Config::new().path(dir.join("db")).open())
                .unwrap_or_else(|_| Err(sled::Error::Corruption { at: None, bt: () }))
        };
        // A database this process just closed can stay locked for a moment while sled's
        // background threads wind down (seen under load when a store is reopened in-process),
        // so a held lock is retried briefly before it is reported.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
        let mut attempt = open();
        while attempt.as_ref().is_err_and(held) && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(20));
            attempt = open();
        }
        let db = attempt
            .map_err(|e| {
                // sled locks the database to one process: name the likely cause.
                let held = held(&e);
                let e = anyhow::Error::from(e);
                if held {
                    e.context(format!(
                        "opening database in {}: another process (a running `firl serve`?) holds it; stop it first",
                        dir.display()
                    ))
                } else if matches!(
                    e.downcast_ref::<sled::Error>(),
                    Some(sled::Error::Corruption { .. })
                ) {
                    anyhow::anyhow!(
                        "opening database in {}: it is damaged (sled found data that fails its checksum); restore the last backup (`firl admin restore`)",
                        dir.display()
                    )
                } else {
                    e.context(format!("opening database in {}", dir.display()))
                }
            })?;
        Ok(db)
    }

    pub fn new(db: sled::Db) -> Result<SledBackend> {
        let trees = Tree::ALL
            .iter()
            .map(|t| {
                db.open_tree(t.name())
                    .with_context(|| format!("opening tree {}", t.name()))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(SledBackend { db, trees })
    }

    fn tree(&self, tree: Tree) -> &sled::Tree {
        &self.trees[tree.index()]
    }
}

impl Backend {
    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>> {
        match self {
            Backend::Sled(s) => Ok(s.tree(tree).get(key)?.map(|v| v.to_vec())),
            Backend::Etcd(e) => e.get(tree, key),
        }
    }

    pub fn contains(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        match self {
            Backend::Sled(s) => Ok(s.tree(tree).contains_key(key)?),
            Backend::Etcd(e) => e.contains(tree, key),
        }
    }

    pub fn is_empty(&self, tree: Tree) -> Result<bool> {
        match self {
            Backend::Sled(s) => Ok(s.tree(tree).is_empty()),
            Backend::Etcd(e) => e.is_empty(tree),
        }
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: Vec<u8>) -> Result<()> {
        match self {
            Backend::Sled(s) => {
                s.tree(tree).insert(key, value)?;
                Ok(())
            }
            Backend::Etcd(e) => e.insert(tree, key, value),
        }
    }

    /// Removes `key`; returns whether it was there.
    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        match self {
            Backend::Sled(s) => Ok(s.tree(tree).remove(key)?.is_some()),
            Backend::Etcd(e) => e.remove(tree, key),
        }
    }

    /// Every entry whose key starts with `prefix`, in key order.
    pub fn scan_prefix(&self, tree: Tree, prefix: &[u8]) -> Entries<'_> {
        match self {
            Backend::Sled(s) => Box::new(s.tree(tree).scan_prefix(prefix).map(owned)),
            Backend::Etcd(e) => Box::new(e.scan_prefix(tree, prefix)),
        }
    }

    /// The entry with the greatest key starting with `prefix`.
    pub fn last_with_prefix(&self, tree: Tree, prefix: &[u8]) -> Result<Option<Entry>> {
        match self {
            Backend::Sled(s) => s
                .tree(tree)
                .scan_prefix(prefix)
                .next_back()
                .map(owned)
                .transpose(),
            Backend::Etcd(e) => e.last_with_prefix(tree, prefix),
        }
    }

    /// Every entry from `start` on, in key order.
    pub fn range_from(&self, tree: Tree, start: Vec<u8>) -> Entries<'_> {
        match self {
            Backend::Sled(s) => Box::new(s.tree(tree).range(start..).map(owned)),
            Backend::Etcd(e) => Box::new(e.scan(tree, &start, None)),
        }
    }

    /// Every entry of the tree, in key order.
    pub fn iter(&self, tree: Tree) -> Entries<'_> {
        match self {
            Backend::Sled(s) => Box::new(s.tree(tree).iter().map(owned)),
            Backend::Etcd(e) => Box::new(e.scan(tree, &[], None)),
        }
    }

    /// Writes `new` under `key` (or removes it, `None`) if the key now holds `old` (`None`:
    /// absent); returns whether it did.
    pub fn compare_and_swap(
        &self,
        tree: Tree,
        key: &[u8],
        old: Option<&[u8]>,
        new: Option<Vec<u8>>,
    ) -> Result<bool> {
        match self {
            Backend::Sled(s) => Ok(s.tree(tree).compare_and_swap(key, old, new)?.is_ok()),
            Backend::Etcd(e) => e.compare_and_swap(tree, key, old, new),
        }
    }

    /// Adds one to the big-endian `u64` under `key` (absent: 0); returns the new value.
    pub fn increment(&self, tree: Tree, key: &[u8]) -> Result<u64> {
        let sled = match self {
            Backend::Sled(s) => s.tree(tree),
            Backend::Etcd(e) => return e.increment(tree, key),
        };
        let next = sled.update_and_fetch(key, |old| {
            let n = old.map_or(0, |b| u64::from_be_bytes(b.try_into().unwrap_or([0; 8])));
            Some((n + 1).to_be_bytes().to_vec())
        })?;
        match next {
            Some(b) => Ok(u64::from_be_bytes(
                b.as_ref().try_into().context("counter width")?,
            )),
            None => bail!("{} vanished", String::from_utf8_lossy(key)),
        }
    }

    /// Runs `body` as one serializable transaction over `trees`: all of its writes or none.
    /// The body may run more than once (on a conflict), so it must only read and write
    /// through the view.
    pub fn transact<R>(
        &self,
        trees: &[Tree],
        body: impl Fn(&TxView) -> Result<R, TxError>,
    ) -> Result<R> {
        match self {
            Backend::Sled(s) => {
                let sled_trees: Vec<&sled::Tree> = trees.iter().map(|t| s.tree(*t)).collect();
                let result = sled_trees.as_slice().transaction(|views| {
                    let view = TxView {
                        trees,
                        inner: TxInner::Sled(views.as_slice()),
                    };
                    body(&view).map_err(|e| match e {
                        TxError::Conflict => ConflictableTransactionError::Conflict,
                        TxError::Abort(e) => ConflictableTransactionError::Abort(e),
                    })
                });
                result.map_err(|e| match e {
                    TransactionError::Abort(e) => e,
                    TransactionError::Storage(e) => e.into(),
                })
            }
            Backend::Etcd(e) => e.transact(|tx| {
                body(&TxView {
                    trees,
                    inner: TxInner::Etcd(tx),
                })
            }),
        }
    }

    /// Waits until every write made so far is on disk (etcd: already, when it answered).
    pub async fn flush(&self) -> Result<()> {
        if let Backend::Sled(s) = self {
            s.db.flush_async().await?;
        }
        Ok(())
    }

    pub fn flush_blocking(&self) -> Result<()> {
        if let Backend::Sled(s) = self {
            s.db.flush()?;
        }
        Ok(())
    }

    /// What the database takes on disk (blobs not included; etcd: its whole database).
    pub fn bytes_on_disk(&self) -> Result<u64> {
        match self {
            Backend::Sled(s) => Ok(s.db.size_on_disk()?),
            Backend::Etcd(e) => e.bytes_on_disk(),
        }
    }

    /// The names of every tree the database holds (sled's own default tree included), in
    /// byte order: what a backup archives.
    pub fn tree_names(&self) -> Vec<Vec<u8>> {
        let mut names: Vec<Vec<u8>> = match self {
            Backend::Sled(s) => s.db.tree_names().iter().map(|n| n.to_vec()).collect(),
            Backend::Etcd(_) => Tree::ALL.iter().map(|t| t.name().into()).collect(),
        };
        names.sort();
        names
    }

    /// Every entry of the tree called `name` (any tree the database holds), in key order.
    pub fn entries_of(&self, name: &[u8]) -> Result<Vec<Entry>> {
        match self {
            Backend::Sled(s) => s.db.open_tree(name)?.iter().map(owned).collect(),
            Backend::Etcd(e) => match Tree::ALL.iter().find(|t| t.name().as_bytes() == name) {
                Some(tree) => e.scan(*tree, &[], None).collect(),
                None => Ok(Vec::new()),
            },
        }
    }

    /// The sled database, for what reads it directly: schema migrations (whose steps are
    /// frozen against sled). `None` on etcd.
    pub fn sled_db(&self) -> Option<&sled::Db> {
        match self {
            Backend::Sled(s) => Some(&s.db),
            Backend::Etcd(_) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Tree;

    #[test]
    fn a_trees_index_is_its_place_in_all() {
        for (i, tree) in Tree::ALL.iter().enumerate() {
            assert_eq!(tree.index(), i, "{}", tree.name());
        }
    }
}
