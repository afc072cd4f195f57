//! Ordered schema migrations, one file per step under `migrations/`. The schema version lives
//! in `meta` under `schema_version` (u32 BE). A database newer than this binary is refused.

use super::BlobStore;
use anyhow::{Context, Result, bail};

#[path = "../../migrations/m0001_initial.rs"]
mod m0001;
#[path = "../../migrations/m0002_weights_to_blobs.rs"]
mod m0002;

/// The schema this binary writes.
pub const SCHEMA_VERSION: u32 = 2;

const KEY: &[u8] = b"schema_version";

pub fn schema_version(db: &sled::Db) -> Result<u32> {
    let meta = db.open_tree("meta")?;
    Ok(match meta.get(KEY)? {
        Some(b) => u32::from_be_bytes(b.as_ref().try_into().context("schema_version width")?),
        None => 0,
    })
}

fn set_version(db: &sled::Db, v: u32) -> Result<()> {
    db.open_tree("meta")?.insert(KEY, &v.to_be_bytes())?;
    db.flush()?;
    Ok(())
}

/// Applies every step after the stored version, in order, recording each one.
pub fn run(db: &sled::Db, blobs: &BlobStore) -> Result<()> {
    let current = schema_version(db)?;
    if current > SCHEMA_VERSION {
        bail!(
            "the database has schema version {current}, newer than this firl binary supports ({SCHEMA_VERSION}); upgrade firl or point --data-dir elsewhere"
        );
    }
    for step in current + 1..=SCHEMA_VERSION {
        let description = match step {
            1 => {
                m0001::apply(db)?;
                m0001::DESCRIPTION
            }
            2 => {
                m0002::apply(db, blobs)?;
                m0002::DESCRIPTION
            }
            _ => unreachable!("every step up to SCHEMA_VERSION has a migration"),
        };
        set_version(db, step)?;
        tracing::info!(step, description, "applied schema migration");
    }
    Ok(())
}

/// Test support: creates a database at exactly `version` without later steps.
pub fn create_at_version(db: &sled::Db, blobs: &BlobStore, version: u32) -> Result<()> {
    for step in 1..=version {
        match step {
            1 => m0001::apply(db)?,
            2 => m0002::apply(db, blobs)?,
            _ => bail!("no migration {step}"),
        }
        set_version(db, step)?;
    }
    Ok(())
}
