//! The vocabulary both store backends share (sled's and etcd's): the trees, an entry, why a
//! transaction stopped, and the errors a caller can act on.

use super::Kind;
use sled::transaction::UnabortableTransactionError;

/// The store's trees: one per record kind, two episode indexes (`outcomes.rs`) and `meta`
/// (schema version, id counters, the acknowledged-writes count).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tree {
    Skills,
    Versions,
    Tasks,
    Demos,
    Controllers,
    Jobs,
    Outcomes,
    EpisodeIds,
    EpisodeLog,
    Meta,
}

impl Tree {
    pub const ALL: [Tree; 10] = [
        Tree::Skills,
        Tree::Versions,
        Tree::Tasks,
        Tree::Demos,
        Tree::Controllers,
        Tree::Jobs,
        Tree::Outcomes,
        Tree::EpisodeIds,
        Tree::EpisodeLog,
        Tree::Meta,
    ];

    /// The tree's name in the database (the record kinds' as [`Kind::tree`] gives them).
    pub fn name(self) -> &'static str {
        match self {
            Tree::Skills => Kind::SkillHead.tree(),
            Tree::Versions => Kind::SkillVersion.tree(),
            Tree::Tasks => Kind::Task.tree(),
            Tree::Demos => Kind::Demo.tree(),
            Tree::Controllers => Kind::Controller.tree(),
            Tree::Jobs => Kind::Job.tree(),
            Tree::Outcomes => Kind::Outcome.tree(),
            Tree::EpisodeIds => "episode_ids",
            Tree::EpisodeLog => "episode_log",
            Tree::Meta => "meta",
        }
    }

    /// The tree that holds records of `kind`.
    pub fn of(kind: Kind) -> Tree {
        match kind {
            Kind::SkillHead => Tree::Skills,
            Kind::SkillVersion => Tree::Versions,
            Kind::Task => Tree::Tasks,
            Kind::Demo => Tree::Demos,
            Kind::Controller => Tree::Controllers,
            Kind::Job => Tree::Jobs,
            Kind::Outcome => Tree::Outcomes,
        }
    }

    /// Its place in [`Tree::ALL`] (the declaration order).
    pub(super) fn index(self) -> usize {
        self as usize
    }
}

/// A key and its value.
pub type Entry = (Vec<u8>, Vec<u8>);

/// Why a transaction's body stopped: a conflict (the backend runs it again) or an error that
/// ends the transaction with nothing written.
pub enum TxError {
    Conflict,
    Abort(anyhow::Error),
}

impl From<UnabortableTransactionError> for TxError {
    fn from(e: UnabortableTransactionError) -> TxError {
        match e {
            UnabortableTransactionError::Conflict => TxError::Conflict,
            UnabortableTransactionError::Storage(e) => TxError::Abort(e.into()),
        }
    }
}

/// What the store's backend reports that a caller (and a client) can act on: the backend is
/// full or a request too large for it (RESOURCE_EXHAUSTED), or it cannot be reached
/// (UNAVAILABLE). Carried inside `anyhow::Error`; `service::error` finds it by downcast.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{0}")]
    Exhausted(String),
    #[error("{0}")]
    Unavailable(String),
}

/// What a stored blob holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BlobState {
    Good,
    Missing,
    /// The file's content hashes to `actual`, not to its name.
    Corrupt {
        actual: String,
    },
}
