//! Content-addressed blobs (weights, long demonstrations), named by their SHA-256 and checked
//! against it on every read: files in a directory (sled's default, or a directory every
//! replica shares), or chunks in etcd ([`super::etcd::blobs`]).
//!
//! As files: `blobs/<first two hex>/<sha256>`. A blob is written to a temporary file,
//! fsynced, then renamed into place (and the directory fsynced), so a reader never sees a
//! partial blob and an acknowledged one survives a crash. An existing file is trusted only
//! after its content hashes to its name.

use super::etcd::{self, EtcdBackend};
pub use super::kv::BlobState;
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Clone)]
pub struct BlobStore {
    place: Place,
}

#[derive(Clone)]
enum Place {
    Dir(PathBuf),
    Etcd(EtcdBackend),
}

impl BlobStore {
    /// Blobs as files under `root` (created if missing).
    pub fn open(root: &Path) -> Result<BlobStore> {
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        Ok(BlobStore {
            place: Place::Dir(root.to_path_buf()),
        })
    }

    /// Blobs as chunks in etcd.
    pub fn in_etcd(backend: EtcdBackend) -> BlobStore {
        BlobStore {
            place: Place::Etcd(backend),
        }
    }

    /// The file of blob `digest` (files only: `None` in etcd).
    pub fn file(&self, digest: &str) -> Option<PathBuf> {
        match &self.place {
            Place::Dir(root) => Some(root.join(&digest[..2]).join(digest)),
            Place::Etcd(_) => None,
        }
    }

    fn path(&self, digest: &str) -> PathBuf {
        self.file(digest).expect("a file blob store")
    }

    /// Stores `bytes`, returning their SHA-256 (hex). Idempotent, also when calls with the
    /// same content run at once: each writes its own temp file and the renames are atomic.
    /// An existing file whose content does not hash to its name is replaced.
    pub fn put(&self, bytes: &[u8]) -> Result<String> {
        if let Place::Etcd(b) = &self.place {
            return etcd::blobs::put(b, bytes);
        }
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
        if let Place::Etcd(b) = &self.place {
            return etcd::blobs::get(b, digest);
        }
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
        if let Place::Etcd(b) = &self.place {
            return etcd::blobs::check(b, digest);
        }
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

    /// The blob's length in bytes (`None`: no such blob).
    pub fn len(&self, digest: &str) -> Result<Option<u64>> {
        check_digest(digest)?;
        match &self.place {
            Place::Etcd(b) => etcd::blobs::len(b, digest),
            Place::Dir(_) => match std::fs::metadata(self.path(digest)) {
                Ok(m) => Ok(Some(m.len())),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(e) => Err(e).with_context(|| format!("reading blob {digest}")),
            },
        }
    }

    /// How many blobs there are and their total size in bytes.
    pub fn usage(&self) -> Result<(usize, u64)> {
        if let Place::Etcd(b) = &self.place {
            let all = etcd::blobs::list(b)?;
            return Ok((all.len(), all.iter().map(|(_, n)| n).sum()));
        }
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

    /// Writes that never became blobs, one line each: a crash's temp files (the file store), or
    /// chunks without a manifest (etcd: a write cut short by a crash or a full database, or
    /// one in progress now). Nothing reads them; they only take space.
    pub fn unfinished(&self) -> Result<Vec<String>> {
        let root = match &self.place {
            Place::Etcd(b) => {
                return Ok(etcd::blobs::unfinished(b)?
                    .into_iter()
                    .map(|(digest, n)| format!("{digest}: {n} chunk(s) and no manifest"))
                    .collect());
            }
            Place::Dir(root) => root,
        };
        let mut out = Vec::new();
        for f in shard_files(root)? {
            let name = f.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                let bytes = f.metadata().map_or(0, |m| m.len());
                out.push(format!(
                    "{}: a temp file of {bytes} bytes",
                    f.path().display()
                ));
            }
        }
        out.sort();
        Ok(out)
    }

    /// The names of every blob (temp files left by a crash are not blobs), sorted.
    pub fn list(&self) -> Result<Vec<String>> {
        let root = match &self.place {
            Place::Etcd(b) => {
                return Ok(etcd::blobs::list(b)?.into_iter().map(|(d, _)| d).collect());
            }
            Place::Dir(root) => root,
        };
        let mut out = Vec::new();
        for f in shard_files(root)? {
            let name = f.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') {
                out.push(name);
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

/// Every file in the store's shard folders (`<root>/<2 hex>/…`): blobs and temp files.
fn shard_files(root: &Path) -> Result<Vec<std::fs::DirEntry>> {
    let mut files = Vec::new();
    for shard in std::fs::read_dir(root)? {
        let shard = shard?;
        if shard.file_type()?.is_dir() {
            for f in std::fs::read_dir(shard.path())? {
                files.push(f?);
            }
        }
    }
    Ok(files)
}
