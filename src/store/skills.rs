//! Typed operations on skills: heads (a skill's latest version number) and versions.

use super::backend::Tree;
use super::records::{self, Record};
use super::{Store, keys};
use crate::records::{SkillHead, SkillVersionRecord, TaskRecord};
use anyhow::{Context, Result};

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
        self.backend.range_from(Tree::Skills, start).map(|kv| {
            let (k, v) = kv?;
            Ok(SkillHead::decode(&k, &v)?)
        })
    }

    /// Whether any skill is stored.
    pub fn has_skills(&self) -> Result<bool> {
        Ok(!self.backend.is_empty(Tree::Skills)?)
    }

    pub fn has_skill(&self, name: &str) -> Result<bool> {
        self.backend.contains(Tree::Skills, &keys::name(name))
    }

    pub fn has_skill_version(&self, name: &str, version: u32) -> Result<bool> {
        self.backend
            .contains(Tree::Versions, &keys::numbered(name, version))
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
        self.backend
            .transact(&[Tree::Versions, Tree::Skills, Tree::Tasks], |tx| {
                tx.insert(Tree::Versions, &version_key, &version_bytes)?;
                tx.insert(Tree::Skills, &head_key, &head_bytes)?;
                for (k, v) in &tasks {
                    tx.insert(Tree::Tasks, k, v)?;
                }
                Ok(())
            })
            .context("storing a skill version")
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
            let Some(old) = self.backend.get(Tree::Versions, &key)? else {
                return Ok(None);
            };
            let mut stored = records::stored_skill_version(&key, &old)?;
            stored.deprecated = true;
            let new = records::encode_stored(&stored);
            if self
                .backend
                .compare_and_swap(Tree::Versions, &key, Some(&old), Some(new))?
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
            .backend
            .insert(Tree::Versions, &key, migrated.as_bytes().to_vec())
            .unwrap();
        let record = store
            .deprecate_skill_version("open-red", 1)
            .unwrap()
            .unwrap();
        assert!(record.deprecated);
        let stored = store.backend.get(Tree::Versions, &key).unwrap().unwrap();
        let expected = migrated.replace("\"deprecated\":false", "\"deprecated\":true");
        assert_eq!(std::str::from_utf8(&stored).unwrap(), expected);
        assert_eq!(store.deprecate_skill_version("open-red", 2).unwrap(), None);
    }
}
