//! The service's storage: sled 0.34 behind this one module, plus a content-addressed blob
//! directory for anything large (sled amplifies values above ~128 KiB badly).
//!
//! Trees: `skills` (name → head), `versions` (name 0x00 version:u32 BE → skill version),
//! `tasks` (name → task), `demos` (task 0x00 id:u64 BE → demonstration), `controllers`
//! (task 0x00 version:u32 BE → controller), `jobs` (id:u64 BE → job), `meta`. Every value is
//! JSON with a `v` format marker. Durability: mutating calls return only after
//! `flush_async` completed, so an acknowledged write survives a crash.

pub mod backup;
pub mod blobs;
pub mod migrate;

pub use blobs::BlobStore;

use anyhow::{Context, Result, bail};
use serde::{Serialize, de::DeserializeOwned};
use std::path::{Path, PathBuf};

/// Values above this size go to the blob store.
pub const INLINE_LIMIT: usize = 64 * 1024;

#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    pub blobs: BlobStore,
    pub skills: sled::Tree,
    pub versions: sled::Tree,
    pub tasks: sled::Tree,
    pub demos: sled::Tree,
    pub controllers: sled::Tree,
    pub jobs: sled::Tree,
    pub meta: sled::Tree,
    dir: PathBuf,
}

pub fn key2(prefix: &str, n: u64, width: usize) -> Vec<u8> {
    let mut k = prefix.as_bytes().to_vec();
    k.push(0);
    k.extend_from_slice(&n.to_be_bytes()[8 - width..]);
    k
}

pub fn prefix(name: &str) -> Vec<u8> {
    let mut k = name.as_bytes().to_vec();
    k.push(0);
    k
}

impl Store {
    /// Opens (creating if needed) the database under `dir`, applying pending migrations.
    pub fn open(dir: &Path) -> Result<Store> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating data directory {}", dir.display()))?;
        let (db, blobs) = Self::open_parts(dir)?;
        migrate::run(&db, &blobs)?;
        Self::with_trees(db, blobs, dir)
    }

    /// Opens an existing database to check it (`firl admin verify`): refuses a missing one
    /// and one at another schema version instead of creating or migrating it.
    pub fn open_existing(dir: &Path) -> Result<Store> {
        if !dir.join("db").is_dir() {
            bail!("{} holds no firl database (no db/ inside)", dir.display());
        }
        let (db, blobs) = Self::open_parts(dir)?;
        let version = migrate::schema_version(&db)?;
        if version != migrate::SCHEMA_VERSION {
            bail!(
                "the database has schema version {version}, this firl binary checks version {}; `firl serve` migrates an older one",
                migrate::SCHEMA_VERSION
            );
        }
        Self::with_trees(db, blobs, dir)
    }

    fn open_parts(dir: &Path) -> Result<(sled::Db, BlobStore)> {
        let db = sled::Config::new()
            .path(dir.join("db"))
            .open()
            .map_err(|e| {
                // sled locks the database to one process: name the likely cause.
                let held = matches!(&e, sled::Error::Io(io) if io.to_string().contains("could not acquire lock"));
                let e = anyhow::Error::from(e);
                if held {
                    e.context(format!(
                        "opening database in {}: another process (a running `firl serve`?) holds it; stop it first",
                        dir.display()
                    ))
                } else {
                    e.context(format!("opening database in {}", dir.display()))
                }
            })?;
        Ok((db, BlobStore::open(&dir.join("blobs"))?))
    }

    fn with_trees(db: sled::Db, blobs: BlobStore, dir: &Path) -> Result<Store> {
        let tree = |name: &str| {
            db.open_tree(name)
                .with_context(|| format!("opening tree {name}"))
        };
        Ok(Store {
            skills: tree("skills")?,
            versions: tree("versions")?,
            tasks: tree("tasks")?,
            demos: tree("demos")?,
            controllers: tree("controllers")?,
            jobs: tree("jobs")?,
            meta: tree("meta")?,
            blobs,
            db,
            dir: dir.to_path_buf(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Waits until everything written so far is on disk (concurrent writers share flushes).
    pub async fn durable(&self) -> Result<()> {
        self.db
            .flush_async()
            .await
            .context("flushing the database")?;
        Ok(())
    }

    pub fn flush_blocking(&self) -> Result<()> {
        self.db.flush().context("flushing the database")?;
        Ok(())
    }

    pub fn put<T: Serialize>(tree: &sled::Tree, key: &[u8], value: &T) -> Result<()> {
        tree.insert(key, serde_json::to_vec(value)?)?;
        Ok(())
    }

    pub fn get<T: DeserializeOwned>(tree: &sled::Tree, key: &[u8]) -> Result<Option<T>> {
        match tree.get(key)? {
            Some(bytes) => Ok(Some(
                serde_json::from_slice(&bytes).context("decoding a stored record")?,
            )),
            None => Ok(None),
        }
    }

    /// All values under `prefix`, in key order.
    pub fn scan<T: DeserializeOwned>(tree: &sled::Tree, prefix: &[u8]) -> Result<Vec<T>> {
        tree.scan_prefix(prefix)
            .map(|kv| {
                let (_, v) = kv?;
                serde_json::from_slice(&v).context("decoding a stored record")
            })
            .collect()
    }

    /// Every (key, value) of a tree in key order, undecoded (for checks that decode them).
    pub fn entries(tree: &sled::Tree) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
        tree.iter()
            .map(|kv| {
                let (k, v) = kv?;
                Ok((k.to_vec(), v.to_vec()))
            })
            .collect()
    }

    /// A monotonically increasing counter in `meta` (job ids, demonstration ids).
    pub fn next_id(&self, name: &str) -> Result<u64> {
        let key = format!("counter.{name}");
        let next = self.meta.update_and_fetch(key.as_bytes(), |old| {
            let n = old.map_or(0, |b| u64::from_be_bytes(b.try_into().unwrap_or([0; 8])));
            Some((n + 1).to_be_bytes().to_vec())
        })?;
        match next {
            Some(b) => Ok(u64::from_be_bytes(
                b.as_ref().try_into().context("counter width")?,
            )),
            None => bail!("counter {name} vanished"),
        }
    }

    /// What sled's files take on disk (the `db/` directory; blobs not included).
    pub fn db_bytes_on_disk(&self) -> Result<u64> {
        Ok(self.db.size_on_disk()?)
    }

    pub fn schema_version(&self) -> Result<u32> {
        migrate::schema_version(&self.db)
    }
}
