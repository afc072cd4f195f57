//! Ordered schema migrations, one file per step under `migrations/` (never edited after it
//! ships), registered once in [`MIGRATIONS`]. The schema version lives in `meta` under
//! `schema_version` (u32 BE). A database newer than this binary is refused.

use super::BlobStore;
use anyhow::{Context, Result, bail};

#[path = "../../migrations/m0001_initial.rs"]
mod m0001;
#[path = "../../migrations/m0002_weights_to_blobs.rs"]
mod m0002;
#[path = "../../migrations/m0003_outcomes.rs"]
mod m0003;

/// One schema step: applying it to a database at schema `number - 1` makes it `number`.
pub struct Migration {
    pub number: u32,
    pub description: &'static str,
    apply: fn(&sled::Db, &BlobStore) -> Result<()>,
}

/// Every migration, in order; the last one's number is [`SCHEMA_VERSION`].
pub const MIGRATIONS: &[Migration] = &[
    Migration {
        number: 1,
        description: m0001::DESCRIPTION,
        apply: |db, _| Ok(m0001::apply(db)?),
    },
    Migration {
        number: 2,
        description: m0002::DESCRIPTION,
        apply: m0002::apply,
    },
    Migration {
        number: 3,
        description: m0003::DESCRIPTION,
        apply: |db, _| Ok(m0003::apply(db)?),
    },
];

/// The schema this binary writes.
pub const SCHEMA_VERSION: u32 = MIGRATIONS[MIGRATIONS.len() - 1].number;

// The steps are numbered 1, 2, 3, ... in order (checked when the crate compiles).
const _: () = {
    let mut i = 0;
    while i < MIGRATIONS.len() {
        assert!(MIGRATIONS[i].number as usize == i + 1);
        i += 1;
    }
};

pub(super) const VERSION_KEY: &[u8] = b"schema_version";

pub(super) fn schema_version(db: &sled::Db) -> Result<u32> {
    let meta = db.open_tree("meta")?;
    Ok(match meta.get(VERSION_KEY)? {
        Some(b) => u32::from_be_bytes(b.as_ref().try_into().context("schema_version width")?),
        None => 0,
    })
}

pub(super) fn set_version(db: &sled::Db, v: u32) -> Result<()> {
    db.open_tree("meta")?
        .insert(VERSION_KEY, &v.to_be_bytes())?;
    db.flush()?;
    Ok(())
}

/// Applies the migrations numbered `after + 1 ..= until`, in order, recording each one.
fn apply(db: &sled::Db, blobs: &BlobStore, after: u32, until: u32) -> Result<()> {
    for step in MIGRATIONS
        .iter()
        .filter(|m| m.number > after && m.number <= until)
    {
        (step.apply)(db, blobs)
            .with_context(|| format!("schema migration {}: {}", step.number, step.description))?;
        set_version(db, step.number)?;
        tracing::info!(
            step = step.number,
            description = step.description,
            "applied schema migration"
        );
    }
    Ok(())
}

/// Applies every step after the stored version.
pub(super) fn run(db: &sled::Db, blobs: &BlobStore) -> Result<()> {
    let current = schema_version(db)?;
    if current > SCHEMA_VERSION {
        bail!(
            "the database has schema version {current}, newer than this firl binary supports ({SCHEMA_VERSION}); upgrade firl or point --data-dir elsewhere"
        );
    }
    apply(db, blobs, current, SCHEMA_VERSION)
}

/// Test support (`raw::RawDb::create_at_version`): a new database at exactly `version`,
/// without the later steps.
pub(super) fn create_at_version(db: &sled::Db, blobs: &BlobStore, version: u32) -> Result<()> {
    if version > SCHEMA_VERSION {
        bail!("no migration {version}: this binary's last is {SCHEMA_VERSION}");
    }
    apply(db, blobs, 0, version)
}
