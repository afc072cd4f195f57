//! Serializable transactions on etcd, optimistically: the body reads through the view (each
//! key's revision is remembered) and its writes are buffered; the commit is one etcd Txn that
//! applies every write only if no key read has changed since. If one has, the body runs
//! again on fresh reads, as sled reruns a conflicting transaction.

use super::EtcdBackend;
use crate::store::kv::StoreError;
use crate::store::kv::{Tree, TxError};
use anyhow::Result;
use etcd_client::{Compare, CompareOp, Txn, TxnOp};
use std::cell::RefCell;
use std::collections::BTreeMap;

/// How many times a transaction runs before it gives up under contention.
const ATTEMPTS: usize = 64;

/// One attempt's reads and buffered writes.
pub struct EtcdTx<'a> {
    backend: &'a EtcdBackend,
    /// Full key → the mod revision it was read at (0: absent).
    reads: RefCell<BTreeMap<Vec<u8>, i64>>,
    /// Full key → the value to write (`None`: remove).
    writes: RefCell<BTreeMap<Vec<u8>, Option<Vec<u8>>>>,
}

impl EtcdTx<'_> {
    pub fn get(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        let full = self.backend.key(tree, key);
        if let Some(written) = self.writes.borrow().get(&full) {
            return Ok(written.clone());
        }
        let read = full.clone();
        let kvs = self
            .backend
            .call(|mut c| {
                let read = read.clone();
                async move { Ok(c.get(read, None).await?.take_kvs()) }
            })
            .map_err(TxError::Abort)?;
        let (revision, value) = match kvs.into_iter().next() {
            Some(kv) => (kv.mod_revision(), Some(kv.value().to_vec())),
            None => (0, None),
        };
        // A key read twice at different revisions has changed under this attempt.
        let mut reads = self.reads.borrow_mut();
        if reads.get(&full).is_some_and(|seen| *seen != revision) {
            return Err(TxError::Conflict);
        }
        reads.insert(full, revision);
        drop(reads);
        value
            .map(|v| self.backend.resolve(v))
            .transpose()
            .map_err(TxError::Abort)
    }

    pub fn insert(&self, tree: Tree, key: &[u8], value: &[u8]) -> Result<(), TxError> {
        self.writes
            .borrow_mut()
            .insert(self.backend.key(tree, key), Some(value.to_vec()));
        Ok(())
    }

    pub fn remove(&self, tree: Tree, key: &[u8]) -> Result<Option<Vec<u8>>, TxError> {
        let old = self.get(tree, key)?;
        self.writes
            .borrow_mut()
            .insert(self.backend.key(tree, key), None);
        Ok(old)
    }

    /// Sends the attempt as one Txn; `false` when a key read had changed (nothing written).
    fn commit(self) -> Result<bool> {
        let reads = self.reads.into_inner();
        let writes = self.writes.into_inner();
        if writes.is_empty() {
            return Ok(true);
        }
        let limits = self.backend.limits();
        if reads.len() > limits.max_txn_ops || writes.len() > limits.max_txn_ops {
            return Err(StoreError::Exhausted(format!(
                "a transaction of {} reads and {} writes is more than etcd's max_txn_ops ({}): nothing was stored; raise etcd's --max-txn-ops and firl's etcd max_txn_ops together",
                reads.len(),
                writes.len(),
                limits.max_txn_ops
            ))
            .into());
        }
        let compares: Vec<Compare> = reads
            .into_iter()
            .map(|(k, rev)| Compare::mod_revision(k, CompareOp::Equal, rev))
            .collect();
        let mut bytes = 0;
        let mut ops = Vec::with_capacity(writes.len());
        for (k, v) in writes {
            bytes += k.len() + v.as_ref().map_or(0, Vec::len);
            ops.push(match v {
                // Large values go to their blob first (idempotent: content-addressed), then
                // the envelope is written with the rest.
                Some(v) => TxnOp::put(k, self.backend.stored(v)?, None),
                None => TxnOp::delete(k, None),
            });
        }
        if bytes > limits.max_request_bytes {
            return Err(StoreError::Exhausted(format!(
                "a transaction of {bytes} bytes is more than etcd's max_request_bytes ({}): nothing was stored; raise etcd's --max-request-bytes and firl's etcd max_request_bytes together",
                limits.max_request_bytes
            ))
            .into());
        }
        self.backend.call(|mut c| {
            let (compares, ops) = (compares.clone(), ops.clone());
            async move {
                let txn = Txn::new().when(compares).and_then(ops);
                Ok(c.txn(txn).await?.succeeded())
            }
        })
    }
}

impl EtcdBackend {
    /// Runs `body` until one attempt commits (see the module's comment); its error ends the
    /// transaction with nothing written.
    pub fn transact<R>(&self, body: impl Fn(&EtcdTx) -> Result<R, TxError>) -> Result<R> {
        super::off_the_workers(|| self.transact_here(body))
    }

    fn transact_here<R>(&self, body: impl Fn(&EtcdTx) -> Result<R, TxError>) -> Result<R> {
        for attempt in 0..ATTEMPTS {
            let tx = EtcdTx {
                backend: self,
                reads: RefCell::default(),
                writes: RefCell::default(),
            };
            match body(&tx) {
                Ok(r) => {
                    if tx.commit()? {
                        return Ok(r);
                    }
                }
                Err(TxError::Conflict) => {}
                Err(TxError::Abort(e)) => return Err(e),
            }
            std::thread::sleep(std::time::Duration::from_millis(backoff_ms(attempt)));
        }
        Err(StoreError::Unavailable(format!(
            "the library is busy: an etcd transaction kept conflicting with other writers ({ATTEMPTS} attempts); nothing was stored, try again"
        ))
        .into())
    }
}

/// A short pause before a retry, spread over threads so that writers that collided do not
/// collide again in step (no randomness: the thread's id and the attempt decide it).
fn backoff_ms(attempt: usize) -> u64 {
    use std::hash::{DefaultHasher, Hash, Hasher};
    let mut h = DefaultHasher::new();
    (std::thread::current().id(), attempt).hash(&mut h);
    h.finish() % (2 + attempt.min(8) as u64) + 1
}
