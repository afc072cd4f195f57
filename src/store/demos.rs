//! Typed operations on demonstrations and their steps.

use super::backend::Tree;
use super::records;
use super::{INLINE_LIMIT, Store, keys};
use crate::demo::DemoStep;
use crate::records::DemoRecord;
use anyhow::{Context, Result, bail};

impl Store {
    /// A new demonstration id of `task` (never reused).
    pub fn next_demo_id(&self, task: &str) -> Result<u64> {
        self.next_id(&format!("demo.{task}"))
    }

    /// Where a new demonstration's steps go: `(Some(steps), None)` inline in its record when
    /// their JSON fits [`INLINE_LIMIT`], else `(None, Some(digest))` of a blob holding that
    /// JSON (written now, content-addressed).
    pub fn place_demo_steps(
        &self,
        steps: Vec<DemoStep>,
    ) -> Result<(Option<Vec<DemoStep>>, Option<String>)> {
        let json = records::encode_demo_steps(&steps)?;
        if json.len() > INLINE_LIMIT {
            Ok((None, Some(self.blobs.put(&json)?)))
        } else {
            Ok((Some(steps), None))
        }
    }

    pub fn put_demo(&self, demo: &DemoRecord) -> Result<()> {
        self.put(demo)
    }

    /// A task's demonstrations, by id.
    pub fn demos(&self, task: &str) -> Result<Vec<DemoRecord>> {
        self.scan(&keys::prefix(task))
    }

    /// A task's first demonstration (the lowest id), reading no other.
    pub fn first_demo(&self, task: &str) -> Result<Option<DemoRecord>> {
        self.scan_first(&keys::prefix(task))
    }

    /// Removes a demonstration; `false` when there was none.
    pub fn remove_demo(&self, task: &str, id: u64) -> Result<bool> {
        self.backend.remove(Tree::Demos, &keys::demo(task, id))
    }

    /// A demonstration's steps, inline or read from its blob (digest checked).
    pub fn demo_steps(&self, demo: &DemoRecord) -> Result<Vec<DemoStep>> {
        match (&demo.steps, &demo.steps_blob) {
            (Some(s), _) => Ok(s.clone()),
            (None, Some(blob)) => {
                let bytes = self.blobs.get(blob)?;
                records::decode_demo_steps(&bytes)
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("steps blob {blob} does not decode"))
            }
            (None, None) => bail!("demonstration {} has no steps", demo.id),
        }
    }
}
