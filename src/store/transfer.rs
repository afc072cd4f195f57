//! Copying a library from sled to etcd (`firl admin migrate`): every blob, then every record
//! as its bytes, then the schema version, so a copy cut short is never taken for a library
//! (a prefix with keys and no schema version is refused at open). The copy is then read
//! back and compared with the source, entry by entry.

use super::backend::{Backend, Tree};
use super::etcd::{EtcdBackend, EtcdOptions};
use super::{BlobStore, SESSION_KEYS, Store, migrate, witness};
use anyhow::{Context, Result, bail};

/// What a migration copied.
#[derive(Debug, Default)]
pub struct Copied {
    pub blobs: usize,
    pub blob_bytes: u64,
    /// (tree, entries) for every tree copied.
    pub trees: Vec<(String, usize)>,
    pub session_keys: bool,
}

impl std::fmt::Display for Copied {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{:<24}{:>10}", "blobs", self.blobs)?;
        writeln!(f, "{:<24}{:>10}", "blob bytes", self.blob_bytes)?;
        for (tree, n) in &self.trees {
            writeln!(f, "{:<24}{:>10}", tree, n)?;
        }
        writeln!(
            f,
            "{:<24}{:>10}",
            "session keys",
            if self.session_keys { "copied" } else { "none" }
        )
    }
}

/// Whether an entry of sled's is the library's (not sled's own bookkeeping or the witness's
/// count, which etcd has no use for) and is copied: the schema version comes last.
fn copied(tree: Tree, key: &[u8]) -> bool {
    !(tree == Tree::Meta && (key == witness::COUNT_KEY || key == migrate::VERSION_KEY))
}

/// Copies the sled library in `source` (checked, at this binary's schema version) and its
/// session keys (the data directory's file, as it is) into an empty etcd prefix, then
/// compares the two.
pub fn sled_to_etcd(
    source: &Store,
    session_keys: Option<Vec<u8>>,
    target: &EtcdOptions,
) -> Result<Copied> {
    if source.is_shared() {
        bail!("the source is already in etcd");
    }
    let etcd = EtcdBackend::connect(target)?;
    if !etcd.is_library_empty()? {
        bail!(
            "etcd prefix {:?} is not empty: migrate into a new prefix (the store URL's /prefix)",
            target.prefix
        );
    }
    let blobs = match &target.blobs_dir {
        Some(dir) => BlobStore::open(dir)?,
        None => BlobStore::in_etcd(etcd.clone()),
    };
    let backend = Backend::Etcd(etcd);
    let mut copied_out = Copied::default();
    for digest in source.blobs.list()? {
        let bytes = source.blobs.get(&digest)?;
        let stored = blobs.put(&bytes)?;
        debug_assert_eq!(stored, digest);
        copied_out.blobs += 1;
        copied_out.blob_bytes += bytes.len() as u64;
    }
    for tree in Tree::ALL {
        let entries = source.backend.entries_of(tree.name().as_bytes())?;
        let mut n = 0;
        for (key, value) in entries.into_iter().filter(|(k, _)| copied(tree, k)) {
            backend.insert(tree, &key, value).with_context(|| {
                format!("copying {} {}", tree.name(), String::from_utf8_lossy(&key))
            })?;
            n += 1;
        }
        copied_out.trees.push((tree.name().to_string(), n));
    }
    if let Some(keys) = session_keys {
        backend.insert(Tree::Meta, SESSION_KEYS, keys)?;
        copied_out.session_keys = true;
    }
    compare(source, &backend, &blobs)?;
    backend.insert(
        Tree::Meta,
        migrate::VERSION_KEY,
        migrate::SCHEMA_VERSION.to_be_bytes().to_vec(),
    )?;
    Ok(copied_out)
}

/// Every copied entry and blob reads back from etcd as it is in sled.
fn compare(source: &Store, target: &Backend, blobs: &BlobStore) -> Result<()> {
    for tree in Tree::ALL {
        let want: Vec<_> = source
            .backend
            .entries_of(tree.name().as_bytes())?
            .into_iter()
            .filter(|(k, _)| copied(tree, k))
            .collect();
        let got: Vec<_> = target
            .entries_of(tree.name().as_bytes())?
            .into_iter()
            .filter(|(k, _)| copied(tree, k) && !(tree == Tree::Meta && k == SESSION_KEYS))
            .collect();
        if want != got {
            bail!(
                "tree {}: the copy differs from the source ({} entries there, {} here)",
                tree.name(),
                want.len(),
                got.len()
            );
        }
    }
    for digest in source.blobs.list()? {
        blobs
            .get(&digest)
            .with_context(|| format!("reading blob {digest} back from the copy"))?;
    }
    Ok(())
}
