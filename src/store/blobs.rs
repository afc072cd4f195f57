//! Content-addressed files: `blobs/<first two hex>/<sha256>`. A blob is written to a temporary
//! file, fsynced, then renamed into place (and the directory fsynced), so a reader never sees
//! a partial blob and an acknowledged one survives a crash. An existing file is trusted only
//! after its content hashes to its name.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub struct BlobStore {
    root: PathBuf,
}

/// What a blob's file holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BlobState {
    Good,
    Missing,
    /// The file's content hashes to `actual`, not to its name.
    Corrupt {
        actual: String,
    },
}

impl BlobStore {
    pub fn open(root: &Path) -> Result<BlobStore> {
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        Ok(BlobStore {
            root: root.to_path_buf(),
        })
    }

    pub(super) fn path(&self, digest: &str) -> PathBuf {
        self.root.join(&digest[..2]).join(digest)
    }

    /// Stores `bytes`, returning their SHA-256 (hex). Idempotent, also when calls with the
    /// same content run at once: each writes its own temp file and the renames are atomic.
    /// An existing file whose content does not hash to its name is replaced.
    pub fn put(&self, bytes: &[u8]) -> Result<String> {
        let digest = crate::policy::skill::sha256_hex(bytes);
        match self.check(&digest)? {
            BlobState::Good => return Ok(digest),
            BlobState::Missing => {}
            BlobState::Corrupt { actual } => {
                tracing::warn!(blob = %digest, %actual, "replacing a corrupt blob file");
            }
        }
        let path = self.path(&digest);
        let dir = path.parent().expect("blob paths have a parent");
        std::fs::create_dir_all(dir)?;
        let mut tmp = tempfile::Builder::new()
            .prefix(&format!(".{digest}."))
            .suffix(".tmp")
            .tempfile_in(dir)
            .with_context(|| format!("creating a temp file in {}", dir.display()))?;
        tmp.write_all(bytes)?;
        tmp.as_file().sync_all()?;
        tmp.persist(&path)
            .map_err(|e| e.error)
            .with_context(|| format!("renaming a temp file to {}", path.display()))?;
        std::fs::File::open(dir)?.sync_all()?;
        Ok(digest)
    }

    /// Reads a blob and verifies its digest.
    pub fn get(&self, digest: &str) -> Result<Vec<u8>> {
        check_digest(digest)?;
        let bytes =
            std::fs::read(self.path(digest)).with_context(|| format!("reading blob {digest}"))?;
        let actual = crate::policy::skill::sha256_hex(&bytes);
        if actual != digest {
            bail!("blob {digest} is corrupt (content hashes to {actual})");
        }
        Ok(bytes)
    }

    /// Whether the blob `digest` is present and intact.
    pub fn check(&self, digest: &str) -> Result<BlobState> {
        check_digest(digest)?;
        let bytes = match std::fs::read(self.path(digest)) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BlobState::Missing),
            Err(e) => return Err(e).with_context(|| format!("reading blob {digest}")),
        };
        let actual = crate::policy::skill::sha256_hex(&bytes);
        Ok(if actual == digest {
            BlobState::Good
        } else {
            BlobState::Corrupt { actual }
        })
    }

    /// How many blob files there are and their total size in bytes.
    pub fn usage(&self) -> Result<(usize, u64)> {
        let names = self.list()?;
        let mut bytes = 0;
        for name in &names {
            match std::fs::metadata(self.path(name)) {
                Ok(m) => bytes += m.len(),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("reading blob {name}")),
            }
        }
        Ok((names.len(), bytes))
    }

    /// The names of every blob file (temp files left by a crash are not blobs), sorted.
    pub fn list(&self) -> Result<Vec<String>> {
        let mut out = Vec::new();
        for shard in std::fs::read_dir(&self.root)? {
            let shard = shard?;
            if !shard.file_type()?.is_dir() {
                continue;
            }
            for f in std::fs::read_dir(shard.path())? {
                let name = f?.file_name().to_string_lossy().into_owned();
                if !name.starts_with('.') {
                    out.push(name);
                }
            }
        }
        out.sort();
        Ok(out)
    }
}

fn check_digest(digest: &str) -> Result<()> {
    if digest.len() != 64 || !digest.bytes().all(|b| b.is_ascii_hexdigit()) {
        bail!("invalid blob digest {digest:?}");
    }
    Ok(())
}
