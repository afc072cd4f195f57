//! The key-value backend under the store's typed operations: named trees of ordered byte keys,
//! single-key reads and writes, compare-and-swap, counters, transactions over several trees
//! and durability. sled is the one backend today (the embedded default); the typed
//! operations in this module's siblings name only [`Backend`] and [`Tree`], so another
//! backend (etcd, for replicas sharing one library) slots in here with the same meaning.

use super::Kind;
use anyhow::{Context, Result, anyhow, bail};
use sled::Transactional;
use sled::transaction::{
    ConflictableTransactionError, TransactionError, TransactionalTree, UnabortableTransactionError,
};
use std::path::Path;

/// The store's trees: one per record kind, two episode indexes (`outcomes.rs`) and `meta`
/// (schema version, id counters, the acknowledged-writes count).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tree {
    Skills,
    Versions,
    Tasks,
    Demos,
    Controllers,
    Jobs,
    Outcomes,
    EpisodeIds,
    EpisodeLog,
    Meta,
}

impl Tree {
    const ALL: [Tree; 10] = [
        Tree::Skills,
        Tree::Versions,
        Tree::Tasks,
        Tree::Demos,
        Tree::Controllers,
        Tree::Jobs,
        Tree::Outcomes,
        Tree::EpisodeIds,
        Tree::EpisodeLog,
        Tree::Meta,
    ];

    /// The tree's name in the database (the record kinds' as [`Kind::tree`] gives them).
    pub fn name(self) -> &'static str {
        match self {
            Tree::Skills => Kind::SkillHead.tree(),
            Tree::Versions => Kind::SkillVersion.tree(),
            Tree::Tasks => Kind::Task.tree(),
            Tree::Demos => Kind::Demo.tree(),
            Tree::Controllers => Kind::Controller.tree(),
            Tree::Jobs => Kind::Job.tree(),
            Tree::Outcomes => Kind::Outcome.tree(),
            Tree::EpisodeIds => "episode_ids",
            Tree::EpisodeLog => "episode_log",
            Tree::Meta => "meta",
        }
    }

    /// The tree that holds records of `kind`.
    pub fn of(kind: Kind) -> Tree {
        match kind {
            Kind::SkillHead => Tree::Skills,
            Kind::SkillVersion => Tree::Versions,
            Kind::Task => Tree::Tasks,
            Kind::Demo => Tree::Demos,
            Kind::Controller => Tree::Controllers,
            Kind::Job => Tree::Jobs,
            Kind::Outcome => Tree::Outcomes,
        }
    }

    /// Its place in [`Tree::ALL`] (the declaration order).
    fn index(self) -> usize {
        self as usize
    }
}

/// A key and its value.
pub type Entry = (Vec<u8>, Vec<u8>);

/// A sled entry as owned bytes.
fn owned(kv: sled::Result<(sled::IVec, sled::IVec)>) -> Result<Entry> {
    let (k, v) = kv?;
    Ok((k.to_vec(), v.to_vec()))
}

/// Why a transaction's body stopped: a conflict (the backend runs it again) or an error that
/// ends the transaction with nothing written.
pub enum TxError {
    Conflict,
    Abort(anyhow::Error),
}

impl From<UnabortableTransactionError> for TxError {
    fn from(e: UnabortableTransactionError) -> TxError {
        match e {
            UnabortableTransactionError::Conflict => TxError::Conflict,
            UnabortableTransactionError::Storage(e) => TxError::Abort(e.into()),
        }
    }
}

/// The trees a transaction reads and writes, as its body sees them.
pub struct TxView<'a> {
    trees: &'a [Tree],
    sled: &'a [TransactionalTree],
}

impl TxView<'_> {
    fn tree(&self, tree: Tree) -> Result<&TransactionalTree, TxError> {
        self.trees
            .iter()
            .position(|t| *t == tree)
            .map(|i| &self.sled[i])
            .ok_or_else(|| {
                TxError::Abort(anyhow!("tree {} is not in the transaction", tree.name()))
            })
    }

    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        Ok(self.tree(tree)?.get(key)?.map(|v| v.to_vec()))
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: &[u8]) -> Result<(), TxError> {
        self.tree(tree)?.insert(key, value)?;
        Ok(())
    }

    /// Removes `key`; returns the value it had.
    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        Ok(self.tree(tree)?.remove(key)?.map(|v| v.to_vec()))
    }
}

/// The store's backend.
#[derive(Clone)]
pub enum Backend {
    Sled(SledBackend),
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
    fn sled(&self, tree: Tree) -> &sled::Tree {
        match self {
            Backend::Sled(s) => s.tree(tree),
        }
    }

    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>> {
        Ok(self.sled(tree).get(key)?.map(|v| v.to_vec()))
    }

    pub fn contains(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        Ok(self.sled(tree).contains_key(key)?)
    }

    pub fn is_empty(&self, tree: Tree) -> bool {
        self.sled(tree).is_empty()
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: Vec<u8>) -> Result<()> {
        self.sled(tree).insert(key, value)?;
        Ok(())
    }

    /// Removes `key`; returns whether it was there.
    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<bool> {
        Ok(self.sled(tree).remove(key)?.is_some())
    }

    /// Every entry whose key starts with `prefix`, in key order.
    pub fn scan_prefix(&self, tree: Tree, prefix: &[u8]) -> impl Iterator<Item = Result<Entry>> {
        self.sled(tree).scan_prefix(prefix).map(owned)
    }

    /// The entry with the greatest key starting with `prefix`.
    pub fn last_with_prefix(&self, tree: Tree, prefix: &[u8]) -> Result<Option<Entry>> {
        self.sled(tree)
            .scan_prefix(prefix)
            .next_back()
            .map(owned)
            .transpose()
    }

    /// Every entry from `start` on, in key order.
    pub fn range_from(&self, tree: Tree, start: Vec<u8>) -> impl Iterator<Item = Result<Entry>> {
        self.sled(tree).range(start..).map(owned)
    }

    /// Every entry of the tree, in key order.
    pub fn iter(&self, tree: Tree) -> impl Iterator<Item = Result<Entry>> {
        self.sled(tree).iter().map(owned)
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
        Ok(self.sled(tree).compare_and_swap(key, old, new)?.is_ok())
    }

    /// Adds one to the big-endian `u64` under `key` (absent: 0); returns the new value.
    pub fn increment(&self, tree: Tree, key: &[u8]) -> Result<u64> {
        let next = self.sled(tree).update_and_fetch(key, |old| {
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
                        sled: views.as_slice(),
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
        }
    }

    /// Waits until every write made so far is on disk.
    pub async fn flush(&self) -> Result<()> {
        match self {
            Backend::Sled(s) => {
                s.db.flush_async().await?;
            }
        }
        Ok(())
    }

    pub fn flush_blocking(&self) -> Result<()> {
        match self {
            Backend::Sled(s) => {
                s.db.flush()?;
            }
        }
        Ok(())
    }

    /// What the database takes on disk (blobs not included).
    pub fn bytes_on_disk(&self) -> Result<u64> {
        match self {
            Backend::Sled(s) => Ok(s.db.size_on_disk()?),
        }
    }

    /// The names of every tree the database holds (sled's own default tree included), in
    /// byte order: what a backup archives.
    pub fn tree_names(&self) -> Vec<Vec<u8>> {
        match self {
            Backend::Sled(s) => {
                let mut names: Vec<Vec<u8>> =
                    s.db.tree_names().iter().map(|n| n.to_vec()).collect();
                names.sort();
                names
            }
        }
    }

    /// Every entry of the tree called `name` (any tree the database holds), in key order.
    pub fn entries_of(&self, name: &[u8]) -> Result<Vec<Entry>> {
        match self {
            Backend::Sled(s) => s.db.open_tree(name)?.iter().map(owned).collect(),
        }
    }

    /// The sled database, for what still reads it directly: schema migrations (whose steps
    /// are frozen against sled) and the backup of every tree.
    pub fn sled_db(&self) -> &sled::Db {
        match self {
            Backend::Sled(s) => &s.db,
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
