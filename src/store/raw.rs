//! Byte-level access to a data directory's database, with no migration and no decoding: for
//! tests that build an old or damaged database (a schema-1 record, a value that is not JSON,
//! a schema newer than the binary) and read what a migration left. The service never uses it;
//! everything else goes through [`super::Store`]'s typed operations.

use super::records::Kind;
use super::{BlobStore, Store, migrate};
use anyhow::Result;
use std::path::Path;

pub struct RawDb {
    db: sled::Db,
    pub blobs: BlobStore,
}

impl RawDb {
    /// Opens (creating if needed) the database under `dir` as it is.
    pub fn open(dir: &Path) -> Result<RawDb> {
        std::fs::create_dir_all(dir)?;
        let (db, blobs) = Store::open_parts(dir)?;
        Ok(RawDb { db, blobs })
    }

    /// A new database under `dir` at exactly schema `version` (the migrations up to it).
    pub fn create_at_version(dir: &Path, version: u32) -> Result<RawDb> {
        let raw = RawDb::open(dir)?;
        migrate::create_at_version(&raw.db, &raw.blobs, version)?;
        Ok(raw)
    }

    pub fn schema_version(&self) -> Result<u32> {
        migrate::schema_version(&self.db)
    }

    pub fn set_schema_version(&self, version: u32) -> Result<()> {
        migrate::set_version(&self.db, version)
    }

    /// Writes `value` as it is under `key` in `kind`'s tree.
    pub fn insert(&self, kind: Kind, key: &[u8], value: &[u8]) -> Result<()> {
        self.db.open_tree(kind.tree())?.insert(key, value)?;
        Ok(())
    }

    /// The bytes under `key` in `kind`'s tree.
    pub fn get(&self, kind: Kind, key: &[u8]) -> Result<Option<Vec<u8>>> {
        Ok(self
            .db
            .open_tree(kind.tree())?
            .get(key)?
            .map(|v| v.to_vec()))
    }

    /// Every (key, value) of `kind`'s tree, in key order.
    pub fn entries(&self, kind: Kind) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
        self.db
            .open_tree(kind.tree())?
            .iter()
            .map(|kv| {
                let (k, v) = kv?;
                Ok((k.to_vec(), v.to_vec()))
            })
            .collect()
    }

    pub fn flush(&self) -> Result<()> {
        self.db.flush()?;
        Ok(())
    }
}
