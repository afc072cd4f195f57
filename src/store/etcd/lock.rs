//! The process's session lease and the library's task lock across replicas.
//!
//! Each process holds one lease, kept alive in the background; the task lock (see
//! `Store::lock_tasks`) is etcd's lock service bound to it, so a replica that dies while
//! holding it frees it when the lease expires, [`LEASE_TTL_S`] seconds later.

use super::EtcdBackend;
use anyhow::Result;
use etcd_client::LockOptions;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

/// Seconds a dead replica's lease outlives it.
pub const LEASE_TTL_S: i64 = 10;

/// The lease id, replaced when the lease was lost (etcd down longer than its TTL).
pub(super) type LeaseId = Arc<AtomicI64>;

/// Keeps the session lease alive every third of its TTL; when it has expired (etcd was
/// unreachable too long) a new one is granted, so later locks work again.
pub(super) fn keep_lease_alive(backend: &EtcdBackend) {
    let client = backend.client();
    let lease = backend.inner.lease.clone();
    backend.runtime().spawn(async move {
        let period = Duration::from_secs((LEASE_TTL_S / 3).max(1) as u64);
        loop {
            tokio::time::sleep(period).await;
            let mut c = client.clone();
            let id = lease.load(Ordering::SeqCst);
            let alive = async {
                let (mut keeper, mut answers) = c.lease_keep_alive(id).await?;
                keeper.keep_alive().await?;
                Ok::<_, etcd_client::Error>(answers.message().await?.is_some_and(|a| a.ttl() > 0))
            };
            match tokio::time::timeout(period, alive).await {
                Ok(Ok(true)) => {}
                Ok(Ok(false)) => {
                    if let Ok(Ok(granted)) =
                        tokio::time::timeout(period, c.lease_grant(LEASE_TTL_S, None)).await
                    {
                        tracing::warn!(
                            old = id,
                            new = granted.id(),
                            "the etcd session lease had expired; granted a new one"
                        );
                        lease.store(granted.id(), Ordering::SeqCst);
                    }
                }
                // etcd unreachable: try again next period.
                _ => {}
            }
        }
    });
}

/// The task lock as held in etcd; released when dropped.
pub struct TaskLock {
    backend: EtcdBackend,
    key: Vec<u8>,
}

impl EtcdBackend {
    /// Waits for the library's task lock (another replica may hold it).
    pub fn lock_tasks(&self) -> Result<TaskLock> {
        let name = self.under("locks/tasks");
        let lease = self.inner.lease.load(Ordering::SeqCst);
        let key = self.call(|mut c| {
            let name = name.clone();
            async move {
                let held = c
                    .lock(name, Some(LockOptions::new().with_lease(lease)))
                    .await?;
                Ok(held.key().to_vec())
            }
        })?;
        Ok(TaskLock {
            backend: self.clone(),
            key,
        })
    }
}

impl Drop for TaskLock {
    fn drop(&mut self) {
        let key = std::mem::take(&mut self.key);
        // If this fails (etcd unreachable), the lease's expiry releases the lock.
        if let Err(e) = self.backend.call(|mut c| {
            let key = key.clone();
            async move {
                c.unlock(key).await?;
                Ok(())
            }
        }) {
            tracing::warn!(error = %format!("{e:#}"), "releasing the task lock in etcd");
        }
    }
}

/// A fit job this process runs, claimed in etcd under its lease: no other replica runs the
/// job while the claim lives, and when this process dies the claim expires with its lease,
/// so another replica takes the job over.
pub struct JobClaim {
    backend: EtcdBackend,
    key: Vec<u8>,
    lease: i64,
}

impl EtcdBackend {
    fn claim_key(&self, job: u64) -> Vec<u8> {
        self.under(&format!("claims/jobs/{job:020}"))
    }

    /// Claims job `job` unless a live replica holds it.
    pub fn claim_job(&self, job: u64) -> Result<Option<JobClaim>> {
        let key = self.claim_key(job);
        let lease = self.inner.lease.load(Ordering::SeqCst);
        let (k, holder) = (key.clone(), format!("pid {}", std::process::id()));
        let claimed = self.call(|mut c| {
            let (k, holder) = (k.clone(), holder.clone());
            async move {
                let txn = etcd_client::Txn::new()
                    .when([etcd_client::Compare::version(
                        k.clone(),
                        etcd_client::CompareOp::Equal,
                        0,
                    )])
                    .and_then([etcd_client::TxnOp::put(
                        k,
                        holder,
                        Some(etcd_client::PutOptions::new().with_lease(lease)),
                    )]);
                Ok(c.txn(txn).await?.succeeded())
            }
        })?;
        Ok(claimed.then(|| JobClaim {
            backend: self.clone(),
            key,
            lease,
        }))
    }

    /// Writes `value` under `key` of `tree` only while `claim` still holds its job (its
    /// lease has not expired and been replaced by another replica's): a replica cut off
    /// from etcd past its lease cannot end a job another one has taken over.
    pub fn put_claimed(
        &self,
        tree: crate::store::kv::Tree,
        key: &[u8],
        value: Vec<u8>,
        claim: &JobClaim,
    ) -> Result<bool> {
        let (full, fence, lease) = (self.key(tree, key), claim.key.clone(), claim.lease);
        let value = self.stored(value)?;
        self.call(|mut c| {
            let (fence, full, value) = (fence.clone(), full.clone(), value.clone());
            async move {
                let txn = etcd_client::Txn::new()
                    .when([etcd_client::Compare::lease(
                        fence,
                        etcd_client::CompareOp::Equal,
                        lease,
                    )])
                    .and_then([etcd_client::TxnOp::put(full, value, None)]);
                Ok(c.txn(txn).await?.succeeded())
            }
        })
    }
}

impl Drop for JobClaim {
    fn drop(&mut self) {
        let (key, lease) = (std::mem::take(&mut self.key), self.lease);
        // Only our own claim is removed; an expired one is already gone.
        let _ = self.backend.call(|mut c| {
            let key = key.clone();
            async move {
                let txn = etcd_client::Txn::new()
                    .when([etcd_client::Compare::lease(
                        key.clone(),
                        etcd_client::CompareOp::Equal,
                        lease,
                    )])
                    .and_then([etcd_client::TxnOp::delete(key, None)]);
                c.txn(txn).await?;
                Ok(())
            }
        });
    }
}
