//! The process's session lease and the library's task lock across replicas.
//!
//! Each process holds one lease, kept alive in the background; the task lock (see
//! `Store::lock_tasks`) is etcd's lock service bound to it, so a replica that dies while
//! holding it frees it when the lease expires, [`LEASE_TTL_S`] seconds later.

use super::EtcdBackend;
use anyhow::Result;
use etcd_client::{Compare, CompareOp, LockOptions, Txn, TxnOp};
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
    let left = backend.inner.left.clone();
    backend.runtime().spawn(async move {
        let period = Duration::from_secs((LEASE_TTL_S / 3).max(1) as u64);
        loop {
            tokio::time::sleep(period).await;
            if left.load(Ordering::SeqCst) {
                return;
            }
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

impl EtcdBackend {
    /// Revokes the session lease (a replica shutting down): every key bound to it (the
    /// leadership, fit claims, the task lock) goes at once, and it is not renewed.
    pub fn leave(&self) {
        self.inner.left.store(true, Ordering::SeqCst);
        let Ok(lease) = self.session_lease() else {
            return;
        };
        if let Err(e) = self.call(|mut c| async move {
            c.lease_revoke(lease).await?;
            Ok(())
        }) {
            tracing::warn!(error = %format!("{e:#}"), "revoking the etcd session lease; it lapses in {LEASE_TTL_S} s");
        }
    }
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
        let lease = self.session_lease()?;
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
    job: u64,
}

impl EtcdBackend {
    fn claim_key(&self, job: u64) -> Vec<u8> {
        self.under(&format!("claims/jobs/{job:020}"))
    }

    /// Claims job `job` unless a live replica holds it.
    pub fn claim_job(&self, job: u64) -> Result<Option<JobClaim>> {
        let key = self.claim_key(job);
        let lease = self.session_lease()?;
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
        if claimed {
            self.inner.claims.lock().expect("claims").insert(job, lease);
        }
        Ok(claimed.then(|| JobClaim {
            backend: self.clone(),
            key,
            lease,
            job,
        }))
    }

    /// Writes `value` under `key` of `tree` only while `claim` still holds its job (its
    /// lease has not expired and been replaced by another replica's) and unless the stored
    /// value is one `ended` accepts (a job another replica cancelled or ended): a replica
    /// cut off from etcd past its lease cannot end a job another one has taken over, and a
    /// cancel stored a moment before is never overwritten (the write compares the key's
    /// revision as read).
    pub fn put_claimed(
        &self,
        tree: crate::store::kv::Tree,
        key: &[u8],
        value: Vec<u8>,
        claim: &JobClaim,
        ended: impl Fn(&[u8]) -> bool,
    ) -> Result<bool> {
        let (full, fence, lease) = (self.key(tree, key), claim.key.clone(), claim.lease);
        let value = self.stored(value)?;
        for _ in 0..16 {
            let read = full.clone();
            let kvs = self.call(|c| {
                let read = read.clone();
                async move { Ok(super::kv(&c).get(read, None).await?.take_kvs()) }
            })?;
            let seen = match kvs.first() {
                Some(kv) => {
                    if ended(&self.resolve(kv.value().to_vec())?) {
                        return Ok(false);
                    }
                    kv.mod_revision()
                }
                None => 0,
            };
            let written = self.call(|mut c| {
                let (fence, full, value) = (fence.clone(), full.clone(), value.clone());
                async move {
                    let txn = Txn::new()
                        .when([
                            Compare::lease(fence.clone(), CompareOp::Equal, lease),
                            Compare::mod_revision(full.clone(), CompareOp::Equal, seen),
                        ])
                        .and_then([TxnOp::put(full, value, None)])
                        .or_else([TxnOp::get(fence, None)]);
                    let answer = c.txn(txn).await?;
                    let held = answer.succeeded()
                        || answer.op_responses().into_iter().any(|r| match r {
                            etcd_client::TxnOpResponse::Get(g) => {
                                g.kvs().first().is_some_and(|kv| kv.lease() == lease)
                            }
                            _ => false,
                        });
                    Ok((answer.succeeded(), held))
                }
            })?;
            match written {
                (true, _) => return Ok(true),
                // The claim is gone: another replica may run the job now.
                (false, false) => return Ok(false),
                // The record changed under us (progress, a cancel): read it again.
                (false, true) => {}
            }
        }
        Err(crate::store::kv::StoreError::Unavailable(format!(
            "the job record {} kept changing while its end was written",
            String::from_utf8_lossy(key)
        ))
        .into())
    }

    /// Writes `value` under `key` of `tree` if no value is there, and, for `job` (a fit's
    /// result), only while this process holds the job's claim: a replica whose claim lapsed
    /// stores nothing another replica's run of the job could collide with. `Ok(false)`
    /// when the key exists already; an error naming the lost claim otherwise.
    pub fn put_new(
        &self,
        tree: crate::store::kv::Tree,
        key: &[u8],
        value: Vec<u8>,
        job: Option<u64>,
    ) -> Result<bool> {
        let full = self.key(tree, key);
        let mut compares = vec![Compare::version(full.clone(), CompareOp::Equal, 0)];
        let mut fence = None;
        if let Some(job) = job {
            let held = self.inner.claims.lock().expect("claims").get(&job).copied();
            let Some(lease) = held else {
                if self.contains(tree, key)? {
                    return Ok(false);
                }
                anyhow::bail!(
                    "job {job} is not claimed by this replica any more (another one took it over): its result is not stored"
                );
            };
            let key = self.claim_key(job);
            compares.push(Compare::lease(key.clone(), CompareOp::Equal, lease));
            fence = Some(key);
        }
        let value = self.stored(value)?;
        let (written, exists) = self.call(|mut c| {
            let (compares, full, value) = (compares.clone(), full.clone(), value.clone());
            async move {
                let txn = Txn::new()
                    .when(compares)
                    .and_then([TxnOp::put(full.clone(), value, None)])
                    .or_else([TxnOp::get(
                        full,
                        Some(etcd_client::GetOptions::new().with_count_only()),
                    )]);
                let answer = c.txn(txn).await?;
                let exists = answer.op_responses().into_iter().any(|r| match r {
                    etcd_client::TxnOpResponse::Get(g) => g.count() > 0,
                    _ => false,
                });
                Ok((answer.succeeded(), exists))
            }
        })?;
        match (written, exists, fence) {
            (true, _, _) => Ok(true),
            (false, true, _) => Ok(false),
            (false, false, Some(_)) => anyhow::bail!(
                "job {} lost its claim (this replica's lease lapsed and another replica took the job over): its result is not stored",
                job.unwrap_or_default()
            ),
            (false, false, None) => Ok(false),
        }
    }
}

impl JobClaim {
    /// Whether the claim is still this process's (its lease has not lapsed).
    pub fn holds(&self) -> Result<bool> {
        let (key, lease) = (self.key.clone(), self.lease);
        self.backend.call(|c| {
            let key = key.clone();
            async move {
                let kvs = super::kv(&c).get(key, None).await?.take_kvs();
                Ok(kvs.first().is_some_and(|kv| kv.lease() == lease))
            }
        })
    }
}

impl Drop for JobClaim {
    fn drop(&mut self) {
        let (key, lease) = (std::mem::take(&mut self.key), self.lease);
        self.backend
            .inner
            .claims
            .lock()
            .expect("claims")
            .remove(&self.job);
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
