//! Typed operations on what fits produce: controller versions and jobs.

use super::backend::{Backend, Tree};
use super::records::{self, Record};
use super::{Store, etcd, keys};
use crate::records::{ControllerRecord, JobRecord};
use anyhow::Result;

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

    pub fn put_controller(&self, controller: &ControllerRecord) -> Result<()> {
        self.put(controller)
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
        if self
            .job(job.id)?
            .is_some_and(|stored| stored.state.is_final())
        {
            return Ok(false);
        }
        self.note(JobRecord::KIND, &job.key());
        let bytes = records::encode_checked(job)?;
        match (&self.backend, &claim.0) {
            (Backend::Etcd(e), Some(c)) => e.put_claimed(Tree::Jobs, &job.key(), bytes, c),
            _ => {
                self.backend.insert(Tree::Jobs, &job.key(), bytes)?;
                Ok(true)
            }
        }
    }
}
