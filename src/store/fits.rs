//! Typed operations on what fits produce: controller versions and jobs.

use super::backend::Tree;
use super::records::Record;
use super::{Store, keys};
use crate::records::{ControllerRecord, JobRecord};
use anyhow::Result;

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
}
