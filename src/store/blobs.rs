//! Content-addressed files: `blobs/<first two hex>/<sha256>`. A blob is written to a temporary
//! file, fsynced, then renamed into place (and the directory fsynced), so a reader never sees
//! a partial blob and an acknowledged one survives a crash.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub struct BlobStore {
    root: PathBuf,
}

impl BlobStore {
    pub fn open(root: &Path) -> Result<BlobStore> {
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        Ok(BlobStore {
            root: root.to_path_buf(),
        })
    }

    fn path(&self, digest: &str) -> PathBuf {
        self.root.join(&digest[..2]).join(digest)
    }

    /// Stores `bytes`, returning their SHA-256 (hex). Idempotent.
    pub fn put(&self, bytes: &[u8]) -> Result<String> {
        let digest = crate::policy::skill::sha256_hex(bytes);
        let path = self.path(&digest);
        if path.exists() {
            return Ok(digest);
        }
        let dir = path.parent().expect("blob paths have a parent");
        std::fs::create_dir_all(dir)?;
        let tmp = dir.join(format!(".{digest}.{}.tmp", std::process::id()));
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, &path)?;
        std::fs::File::open(dir)?.sync_all()?;
        Ok(digest)
    }

    /// Reads a blob and verifies its digest.
    pub fn get(&self, digest: &str) -> Result<Vec<u8>> {
        if digest.len() != 64 || !digest.bytes().all(|b| b.is_ascii_hexdigit()) {
            bail!("invalid blob digest {digest:?}");
        }
        let bytes =
            std::fs::read(self.path(digest)).with_context(|| format!("reading blob {digest}"))?;
        let actual = crate::policy::skill::sha256_hex(&bytes);
        if actual != digest {
            bail!("blob {digest} is corrupt (content hashes to {actual})");
        }
        Ok(bytes)
    }
}
