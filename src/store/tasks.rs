//! Typed operations on tasks.

use super::backend::Tree;
use super::records::{Record, encode_checked};
use super::{Store, keys};
use crate::records::TaskRecord;
use anyhow::Result;

impl Store {
    pub fn task(&self, name: &str) -> Result<Option<TaskRecord>> {
        self.get(&keys::name(name))
    }

    /// Every task, in name order.
    pub fn tasks(&self) -> Result<Vec<TaskRecord>> {
        self.scan(&[])
    }

    /// Stores a new task; `false` (and nothing written) when a task of that name exists. An
    /// insert-if-absent by compare-and-swap, so two creators never both succeed.
    pub fn insert_task(&self, task: &TaskRecord) -> Result<bool> {
        self.note(TaskRecord::KIND, &task.key());
        self.backend
            .compare_and_swap(Tree::Tasks, &task.key(), None, Some(encode_checked(task)?))
    }

    /// Writes `task` over the stored one (callers serialise read-modify-write).
    pub fn put_task(&self, task: &TaskRecord) -> Result<()> {
        self.put(task)
    }
}
