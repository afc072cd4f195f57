//! Typed operations on episode outcomes: each controller version's counts, and the index of
//! recent episode ids that makes a report count once. A report updates the counts and the
//! index in one sled transaction, so a crash never leaves an episode counted but not
//! remembered (or the reverse).

use super::backend::{Tree, TxError, TxView};
use super::records::Record;
use super::{Store, keys};
use crate::records::OutcomeRecord;
use crate::records::outcomes::{EpisodeReport, OutcomeCounts, REMEMBERED_EPISODES};
use anyhow::{Result, anyhow};

/// `task 0x00 version seq`: a version's `seq`-th reported episode in `episode_log`.
fn log_key(task: &str, version: u32, seq: u64) -> Vec<u8> {
    [keys::numbered(task, version).as_slice(), &seq.to_be_bytes()].concat()
}

fn id_key(task: &str, episode_id: &str) -> Vec<u8> {
    [keys::prefix(task).as_slice(), episode_id.as_bytes()].concat()
}

fn aborted(e: impl std::fmt::Display) -> TxError {
    TxError::Abort(anyhow!("{e}"))
}

/// A version's stored outcome record inside a transaction, or a new empty one.
fn stored_or_new(
    tx: &TxView,
    key: &[u8],
    task: &str,
    version: u32,
) -> Result<OutcomeRecord, TxError> {
    Ok(match tx.get(Tree::Outcomes, key)? {
        Some(bytes) => OutcomeRecord::decode(key, &bytes).map_err(aborted)?,
        None => OutcomeRecord {
            task: task.into(),
            version,
            counts: OutcomeCounts::default(),
        },
    })
}

impl Store {
    /// Counts `report` for `task`'s controller `version` unless its episode id is already
    /// remembered, adding `shadow` (steps, agreed) either way. Returns whether it was counted
    /// and the version's counts after.
    pub fn record_episode(
        &self,
        task: &str,
        version: u32,
        report: &EpisodeReport,
        shadow: (u64, u64),
    ) -> Result<(bool, OutcomeCounts)> {
        let key = keys::numbered(task, version);
        let id = id_key(task, &report.episode_id);
        let trees = [Tree::Outcomes, Tree::EpisodeIds, Tree::EpisodeLog];
        self.backend.transact(&trees, |tx| {
            let mut record = stored_or_new(tx, &key, task, version)?;
            record.counts.shadow_steps += shadow.0;
            record.counts.shadow_agreed += shadow.1;
            let fresh = tx.get(Tree::EpisodeIds, &id)?.is_none();
            if fresh {
                record.counts.add(report);
                let seq = record.counts.episodes;
                tx.insert(
                    Tree::EpisodeIds,
                    &id,
                    &[version.to_be_bytes().as_slice(), &seq.to_be_bytes()].concat(),
                )?;
                tx.insert(
                    Tree::EpisodeLog,
                    &log_key(task, version, seq),
                    report.episode_id.as_bytes(),
                )?;
                if seq > REMEMBERED_EPISODES {
                    let old = log_key(task, version, seq - REMEMBERED_EPISODES);
                    if let Some(old_id) = tx.remove(Tree::EpisodeLog, &old)? {
                        tx.remove(
                            Tree::EpisodeIds,
                            &[keys::prefix(task).as_slice(), &old_id].concat(),
                        )?;
                    }
                }
            }
            if fresh || shadow != (0, 0) {
                tx.insert(Tree::Outcomes, &key, &record.encode())?;
            }
            Ok((fresh, record.counts))
        })
    }

    /// Adds a shadow candidate's agreement to its counts (a transaction too, so it cannot
    /// overwrite an episode counted at the same moment).
    pub fn add_shadow(&self, task: &str, version: u32, steps: u64, agreed: u64) -> Result<()> {
        let key = keys::numbered(task, version);
        self.backend.transact(&[Tree::Outcomes], |tx| {
            let mut record = stored_or_new(tx, &key, task, version)?;
            record.counts.shadow_steps += steps;
            record.counts.shadow_agreed += agreed;
            tx.insert(Tree::Outcomes, &key, &record.encode())?;
            Ok(())
        })
    }

    /// A version's counts (zero when nothing was reported).
    pub fn outcome_counts(&self, task: &str, version: u32) -> Result<OutcomeCounts> {
        Ok(self
            .get::<OutcomeRecord>(&keys::numbered(task, version))?
            .map(|r| r.counts)
            .unwrap_or_default())
    }

    /// Every version of `task` with reported outcomes, by version.
    pub fn task_outcomes(&self, task: &str) -> Result<Vec<(u32, OutcomeCounts)>> {
        Ok(self
            .scan::<OutcomeRecord>(&keys::prefix(task))?
            .into_iter()
            .map(|r| (r.version, r.counts))
            .collect())
    }
}
