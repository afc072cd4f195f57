//! Typed operations on what fits produce: controller versions and jobs.

use super::backend::{Backend, Tree, TxError};
use super::records::{self, Record};
use super::{Store, etcd, keys};
use crate::records::{ControllerRecord, JobRecord, JobStateRecord};
use anyhow::{Context, Result};

fn refit_marker(task: &str) -> Vec<u8> {
    format!("refit.{task}").into_bytes()
}

/// A fit job this process may run (see [`Store::claim_job`]); released when dropped.
pub struct JobClaim(Option<etcd::JobClaim>);

impl Store {
    /// The highest controller version of `task` (0: none yet).
    pub fn latest_controller_version(&self, task: &str) -> Result<u32> {
        match self
            .backend
            .last_with_prefix(Tree::Controllers, &keys::prefix(task))?
        {
            Some((k, v)) => Ok(ControllerRecord::decode(&k, &v)?.version),
            None => Ok(0),
        }
    }

    pub fn controller(&self, task: &str, version: u32) -> Result<Option<ControllerRecord>> {
        self.get(&keys::numbered(task, version))
    }

    /// Whether `task` has controller `version`, without decoding it (its layers).
    pub fn has_controller(&self, task: &str, version: u32) -> Result<bool> {
        self.backend
            .contains(Tree::Controllers, &keys::numbered(task, version))
    }

    /// Stores a new controller version. Versions are never rewritten: a version that exists
    /// already is refused (on etcd two replicas could otherwise both allocate it if the task
    /// lock lapsed), and on etcd a fit job's controller is stored only while this replica
    /// holds the job's claim (`controller.job_id`), so a replica cut off past its lease does
    /// not store a result beside the replica that took the job over.
    pub fn put_controller(&self, controller: &ControllerRecord) -> Result<()> {
        let key = controller.key();
        self.note(ControllerRecord::KIND, &key);
        let bytes = records::encode_checked(controller)?;
        let stored = match &self.backend {
            Backend::Etcd(e) => {
                let job = (controller.job_id != 0).then_some(controller.job_id);
                e.put_new(Tree::Controllers, &key, bytes, job)?
            }
            Backend::Sled(_) => {
                self.backend
                    .compare_and_swap(Tree::Controllers, &key, None, Some(bytes))?
            }
        };
        if !stored {
            anyhow::bail!(
                "controller {} of task {} exists already: versions are never rewritten",
                controller.version,
                controller.task
            );
        }
        Ok(())
    }

    /// A new job id (never reused).
    pub fn next_job_id(&self) -> Result<u64> {
        self.next_id("job")
    }

    pub fn job(&self, id: u64) -> Result<Option<JobRecord>> {
        self.get(&keys::job(id))
    }

    /// Every job, by id.
    pub fn jobs(&self) -> Result<Vec<JobRecord>> {
        self.scan(&[])
    }

    pub fn put_job(&self, job: &JobRecord) -> Result<()> {
        self.put(job)
    }

    /// Queues `job`, an automatic refit, unless one for its task is queued already (in a
    /// shared library another replica may have queued it a moment ago): returns that one
    /// then, and stores nothing. One transaction over the job and the task's marker
    /// (`meta/refit.<task>`, the queued refit's id), so two refits queued at once on two
    /// replicas become one; the marker goes when the refit starts ([`Store::refit_started`]).
    pub fn queue_refit(&self, job: &JobRecord) -> Result<Option<JobRecord>> {
        let marker = refit_marker(&job.task);
        let (key, bytes) = (job.key(), records::encode_checked(job)?);
        self.note(JobRecord::KIND, &key);
        self.backend
            .transact(&[Tree::Jobs, Tree::Meta], |tx| {
                if let Some(id) = tx.get(Tree::Meta, &marker)?
                    && let Ok(id) = <[u8; 8]>::try_from(id.as_slice())
                    && let Some(stored) = tx.get(Tree::Jobs, &keys::job(u64::from_be_bytes(id)))?
                {
                    let queued = JobRecord::decode(&keys::job(u64::from_be_bytes(id)), &stored)
                        .map_err(|e| TxError::Abort(e.into()))?;
                    if queued.state == JobStateRecord::Queued {
                        return Ok(Some(queued));
                    }
                }
                tx.insert(Tree::Jobs, &key, &bytes)?;
                tx.insert(Tree::Meta, &marker, &job.id.to_be_bytes())?;
                Ok(None)
            })
            .context("queueing a refit")
    }

    /// The refit `id` of `task` started: a change from now on needs a refit of its own.
    pub fn refit_started(&self, task: &str, id: u64) -> Result<()> {
        self.backend.compare_and_swap(
            Tree::Meta,
            &refit_marker(task),
            Some(&id.to_be_bytes()),
            None,
        )?;
        Ok(())
    }

    /// Claims job `id` for this process to run: always on sled (one process owns the
    /// library); on etcd unless another live replica holds it (`None`).
    pub fn claim_job(&self, id: u64) -> Result<Option<JobClaim>> {
        match &self.backend {
            Backend::Sled(_) => Ok(Some(JobClaim(None))),
            Backend::Etcd(e) => Ok(e.claim_job(id)?.map(|c| JobClaim(Some(c)))),
        }
    }

    /// Stores `job` as its claim's holder sees it; `false`, and nothing written, when the
    /// stored job has ended already (cancelled meanwhile, or ended by a replica that took
    /// it over) or the claim was lost: a job ends once.
    pub fn put_claimed_job(&self, job: &JobRecord, claim: &JobClaim) -> Result<bool> {
        let key = job.key();
        self.note(JobRecord::KIND, &key);
        let bytes = records::encode_checked(job)?;
        let ended = |stored: &[u8]| {
            JobRecord::decode(&key, stored).is_ok_and(|stored| stored.state.is_final())
        };
        match (&self.backend, &claim.0) {
            // The stored job is read and compared in the write's transaction.
            (Backend::Etcd(e), Some(c)) => e.put_claimed(Tree::Jobs, &key, bytes, c, ended),
            _ => {
                // One process owns a sled library; its job records change under the
                // runner's own hand only (a cancel sets the runner's flag).
                if self
                    .backend
                    .get(Tree::Jobs, &key)?
                    .is_some_and(|s| ended(&s))
                {
                    return Ok(false);
                }
                self.backend.insert(Tree::Jobs, &key, bytes)?;
                Ok(true)
            }
        }
    }

    /// Whether `claim` still holds its job (always on sled).
    pub fn claim_holds(&self, claim: &JobClaim) -> Result<bool> {
        match &claim.0 {
            Some(c) => c.holds(),
            None => Ok(true),
        }
    }
}
