//! Typed operations on skills: heads (a skill's latest version number) and versions.

use super::records::{self, Record};
use super::{Store, keys};
use crate::records::{SkillHead, SkillVersionRecord, TaskRecord};
use anyhow::{Result, anyhow};
use sled::Transactional;
use sled::transaction::{ConflictableTransactionError, TransactionError};

impl Store {
    pub fn skill_head(&self, name: &str) -> Result<Option<SkillHead>> {
        self.get(&keys::name(name))
    }

    /// Skill heads in name order, from the first name after `after` (`""`: from the start).
    pub fn skill_heads_after(&self, after: &str) -> impl Iterator<Item = Result<SkillHead>> + '_ {
        let start = if after.is_empty() {
            Vec::new()
        } else {
            keys::prefix(after)
        };
        self.trees.skills.range(start..).map(|kv| {
            let (k, v) = kv?;
            Ok(SkillHead::decode(&k, &v)?)
        })
    }

    /// Whether any skill is stored.
    pub fn has_skills(&self) -> bool {
        !self.trees.skills.is_empty()
    }

    pub fn has_skill(&self, name: &str) -> Result<bool> {
        Ok(self.trees.skills.contains_key(keys::name(name))?)
    }

    pub fn has_skill_version(&self, name: &str, version: u32) -> Result<bool> {
        Ok(self
            .trees
            .versions
            .contains_key(keys::numbered(name, version))?)
    }

    /// Every version of `name`, oldest first.
    pub fn skill_versions(&self, name: &str) -> Result<Vec<SkillVersionRecord>> {
        self.scan(&keys::prefix(name))
    }

    pub fn skill_version(&self, name: &str, version: u32) -> Result<Option<SkillVersionRecord>> {
        self.get(&keys::numbered(name, version))
    }

    /// Stores a new skill version, makes it the skill's latest, and rewrites `tasks` (those
    /// the new version changed: pool entries pinned before a breaking version), all in one
    /// transaction: a crash leaves all of it or none.
    pub fn put_skill_version(
        &self,
        version: &SkillVersionRecord,
        tasks: &[TaskRecord],
    ) -> Result<()> {
        let head = SkillHead {
            name: version.name.clone(),
            latest: version.version,
        };
        self.note(SkillVersionRecord::KIND, &version.key());
        // Encoded before the transaction: its closure may run more than once.
        let (version_key, version_bytes) = (version.key(), records::encode_checked(version)?);
        let (head_key, head_bytes) = (head.key(), records::encode_checked(&head)?);
        let tasks = tasks
            .iter()
            .map(|t| Ok((t.key(), records::encode_checked(t)?)))
            .collect::<Result<Vec<_>>>()?;
        let written = (&self.trees.versions, &self.trees.skills, &self.trees.tasks).transaction(
            |(versions, skills, task_tree)| {
                versions.insert(version_key.as_slice(), version_bytes.as_slice())?;
                skills.insert(head_key.as_slice(), head_bytes.as_slice())?;
                for (k, v) in &tasks {
                    task_tree.insert(k.as_slice(), v.as_slice())?;
                }
                Ok::<_, ConflictableTransactionError<()>>(())
            },
        );
        written.map_err(|e| match e {
            TransactionError::Storage(e) => anyhow!(e).context("storing a skill version"),
            TransactionError::Abort(()) => anyhow!("storing a skill version: aborted"),
        })
    }

    /// Marks a version deprecated; returns it, or `None` when there is no such version. The
    /// stored record is rewritten as it was but for the flag (its `v` included), by
    /// compare-and-swap, so a concurrent rewrite is never lost.
    pub fn deprecate_skill_version(
        &self,
        name: &str,
        version: u32,
    ) -> Result<Option<SkillVersionRecord>> {
        let key = keys::numbered(name, version);
        loop {
            let Some(old) = self.trees.versions.get(&key)? else {
                return Ok(None);
            };
            let mut stored = records::stored_skill_version(&key, &old)?;
            stored.deprecated = true;
            let new = records::encode_stored(&stored);
            if self
                .trees
                .versions
                .compare_and_swap(&key, Some(&old), Some(new))?
                .is_ok()
            {
                return Ok(Some(stored.into()));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deprecating_keeps_the_stored_format_marker() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let line = include_str!("../../tests/fixtures/store/skill_versions.jsonl")
            .lines()
            .next()
            .unwrap();
        // A version as migration 2 leaves it: marked v2, otherwise a v1 record.
        let migrated = line.replacen("{\"v\":1,", "{\"v\":2,", 1);
        let key = keys::numbered("open-red", 1);
        store
            .trees
            .versions
            .insert(&key, migrated.as_bytes())
            .unwrap();
        let record = store
            .deprecate_skill_version("open-red", 1)
            .unwrap()
            .unwrap();
        assert!(record.deprecated);
        let stored = store.trees.versions.get(&key).unwrap().unwrap();
        let expected = migrated.replace("\"deprecated\":false", "\"deprecated\":true");
        assert_eq!(std::str::from_utf8(&stored).unwrap(), expected);
        assert_eq!(store.deprecate_skill_version("open-red", 2).unwrap(), None);
    }
}
