//! `firl admin backup` / `firl admin restore`: the whole data directory in one gzip'd tar file.
//!
//! The archive holds `manifest.json` first, then one entry per sled tree (`db/<tree>`: every
//! key and value, each as a big-endian u32 length and its bytes, in key order), then every blob
//! file (`blobs/<sha256>`). The manifest lists every entry with its size and SHA-256, and the
//! SHA-256 of the whole: of one line `<sha256> <bytes> <path>\n` per entry, in order, so it
//! covers every entry's name and content. These checksums find corruption (a bad disk, a
//! truncated copy); they are not a signature against someone who rewrites the manifest too.
//!
//! Consistency: the backup reads a [`Store`], which holds sled's exclusive lock on the
//! database, so no server can write while it runs (and a running server makes it fail to
//! open): the server must be stopped. Restore checks every entry against the manifest before
//! it writes anything, writes into a temporary directory beside the target, checks every entry
//! again as it writes it, and only then renames that directory into place.

use super::{BlobStore, Store, migrate};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;
use std::io::{Read, Write};
use std::path::Path;

/// The archive layout this binary writes and reads.
pub const FORMAT: u32 = 1;
const MANIFEST: &str = "manifest.json";

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Manifest {
    /// [`FORMAT`].
    v: u32,
    firl_version: String,
    schema_version: u32,
    created_unix_s: u64,
    entries: Vec<Entry>,
    /// SHA-256 of [`whole_digest`]'s lines.
    sha256: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Entry {
    path: String,
    bytes: u64,
    sha256: String,
}

/// What a backup holds (printed by `firl admin backup` and `restore`).
#[derive(Debug)]
pub struct Summary {
    pub schema_version: u32,
    /// Records per tree, in archive order.
    pub trees: Vec<(String, usize)>,
    pub blobs: usize,
    /// Bytes of all entries, uncompressed.
    pub bytes: u64,
    pub sha256: String,
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<24}{:>10}", "schema version", self.schema_version)?;
        for (tree, n) in &self.trees {
            writeln!(f, "{:<24}{n:>10} records", format!("tree {tree}"))?;
        }
        writeln!(f, "{:<24}{:>10}", "blobs", self.blobs)?;
        writeln!(f, "{:<24}{:>10} (uncompressed)", "bytes", self.bytes)?;
        writeln!(f, "sha256 {}", self.sha256)
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

fn whole_digest(entries: &[Entry]) -> String {
    let mut h = Sha256::new();
    for e in entries {
        h.update(format!("{} {} {}\n", e.sha256, e.bytes, e.path));
    }
    hex::encode(h.finalize())
}

/// Tree names become archive paths: only the names firl and sled use (letters, digits, `_`).
fn tree_path(name: &[u8]) -> Result<String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.iter().all(|b| b.is_ascii_alphanumeric() || *b == b'_');
    if !ok {
        bail!(
            "the database has a tree named {:?}, which firl does not create",
            String::from_utf8_lossy(name)
        );
    }
    Ok(format!("db/{}", String::from_utf8_lossy(name)))
}

fn encode_tree(entries: Vec<(Vec<u8>, Vec<u8>)>) -> Result<(Vec<u8>, usize)> {
    let mut out = Vec::new();
    let mut n = 0;
    for (k, v) in entries {
        for part in [&k[..], &v[..]] {
            out.extend_from_slice(&u32::try_from(part.len())?.to_be_bytes());
            out.extend_from_slice(part);
        }
        n += 1;
    }
    Ok((out, n))
}

fn take_part(path: &str, bytes: &mut &[u8]) -> Result<Vec<u8>> {
    let bad = || anyhow::anyhow!("entry {path}: truncated record");
    let len: [u8; 4] = bytes.get(..4).ok_or_else(bad)?.try_into()?;
    let len = u32::from_be_bytes(len) as usize;
    let part = bytes.get(4..4 + len).ok_or_else(bad)?.to_vec();
    *bytes = &bytes[4 + len..];
    Ok(part)
}

fn decode_tree(path: &str, mut bytes: &[u8]) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let k = take_part(path, &mut bytes)?;
        let v = take_part(path, &mut bytes)?;
        out.push((k, v));
    }
    Ok(out)
}

fn header(bytes: u64, mtime: u64) -> tar::Header {
    let mut h = tar::Header::new_gnu();
    h.set_size(bytes);
    h.set_mode(0o644);
    h.set_mtime(mtime);
    h.set_entry_type(tar::EntryType::Regular);
    h
}

/// Writes a backup of `store` to `out` (which must not exist yet): a temp file beside it,
/// fsynced, then renamed, so `out` is either absent or complete.
pub fn backup(store: &Store, out: &Path) -> Result<Summary> {
    if out.exists() {
        bail!("{} exists; choose a new file name", out.display());
    }
    let created_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs();
    let mut dumps = Vec::new();
    let mut trees = Vec::new();
    for name in store.backend.tree_names() {
        let path = tree_path(&name)?;
        let (bytes, n) = encode_tree(store.backend.entries_of(&name)?)?;
        trees.push((path["db/".len()..].to_string(), n));
        dumps.push((path, bytes));
    }
    let blobs = store.blobs.list()?;
    let mut entries: Vec<Entry> = dumps
        .iter()
        .map(|(path, bytes)| Entry {
            path: path.clone(),
            bytes: bytes.len() as u64,
            sha256: sha256_hex(bytes),
        })
        .collect();
    for digest in &blobs {
        let bytes = store
            .blobs
            .len(digest)?
            .with_context(|| format!("reading blob {digest}: it vanished"))?;
        entries.push(Entry {
            path: format!("blobs/{digest}"),
            bytes,
            sha256: digest.clone(),
        });
    }
    let manifest = Manifest {
        v: FORMAT,
        firl_version: env!("CARGO_PKG_VERSION").into(),
        schema_version: store.schema_version()?,
        created_unix_s,
        sha256: whole_digest(&entries),
        entries,
    };
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".firl-backup.")
        .tempfile_in(dir)
        .with_context(|| format!("creating a temp file in {}", dir.display()))?;
    let gz = flate2::write::GzEncoder::new(tmp, flate2::Compression::default());
    let mut tar = tar::Builder::new(gz);
    let json = serde_json::to_vec_pretty(&manifest)?;
    tar.append_data(
        &mut header(json.len() as u64, created_unix_s),
        MANIFEST,
        &json[..],
    )?;
    for (path, bytes) in &dumps {
        tar.append_data(
            &mut header(bytes.len() as u64, created_unix_s),
            path,
            &bytes[..],
        )?;
    }
    for digest in &blobs {
        // `get` checks the content against its name, which the manifest already holds.
        let bytes = store.blobs.get(digest)?;
        tar.append_data(
            &mut header(bytes.len() as u64, created_unix_s),
            format!("blobs/{digest}"),
            &bytes[..],
        )?;
    }
    let mut tmp = tar.into_inner()?.finish()?;
    tmp.flush()?;
    tmp.as_file().sync_all()?;
    tmp.persist_noclobber(out)
        .map_err(|e| e.error)
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::File::open(dir)?.sync_all()?;
    Ok(summary(&manifest, trees))
}

fn summary(m: &Manifest, trees: Vec<(String, usize)>) -> Summary {
    Summary {
        schema_version: m.schema_version,
        trees,
        blobs: m
            .entries
            .iter()
            .filter(|e| e.path.starts_with("blobs/"))
            .count(),
        bytes: m.entries.iter().map(|e| e.bytes).sum(),
        sha256: m.sha256.clone(),
    }
}

/// What an entry path stands for.
enum Target {
    Tree(String),
    Blob(String),
}

fn target(path: &str) -> Result<Target> {
    if let Some(name) = path.strip_prefix("db/") {
        tree_path(name.as_bytes())?;
        return Ok(Target::Tree(name.into()));
    }
    if let Some(d) = path.strip_prefix("blobs/")
        && d.len() == 64
        && d.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
    {
        return Ok(Target::Blob(d.into()));
    }
    bail!("entry {path}: not a path firl writes")
}

/// Reads the archive, checking the manifest and then each entry against it in order, and
/// hands each checked entry to `each` (nothing, in the checking pass).
fn read_checked(
    from: &Path,
    mut each: impl FnMut(&Entry, Vec<u8>) -> Result<()>,
) -> Result<Manifest> {
    let file = std::fs::File::open(from).with_context(|| format!("opening {}", from.display()))?;
    let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(file));
    let mut entries = archive
        .entries()
        .with_context(|| format!("reading {}", from.display()))?;
    let mut first = entries
        .next()
        .ok_or_else(|| anyhow::anyhow!("{} is empty", from.display()))?
        .with_context(|| format!("reading {}", from.display()))?;
    if first.path()?.to_string_lossy() != MANIFEST {
        bail!("{} does not start with {MANIFEST}", from.display());
    }
    let mut json = Vec::new();
    first
        .read_to_end(&mut json)
        .with_context(|| format!("reading entry {MANIFEST}"))?;
    let m: Manifest = serde_json::from_slice(&json)
        .with_context(|| format!("entry {MANIFEST}: does not decode"))?;
    if m.v != FORMAT {
        bail!(
            "entry {MANIFEST}: archive format {}, this binary reads {FORMAT}",
            m.v
        );
    }
    if m.schema_version > migrate::SCHEMA_VERSION {
        bail!(
            "the backup has schema version {}, newer than this firl binary supports ({})",
            m.schema_version,
            migrate::SCHEMA_VERSION
        );
    }
    let whole = whole_digest(&m.entries);
    if whole != m.sha256 {
        bail!(
            "entry {MANIFEST}: its entry list hashes to {whole}, the manifest says {}",
            m.sha256
        );
    }
    for e in &m.entries {
        if let Target::Blob(d) = target(&e.path)?
            && d != e.sha256
        {
            bail!(
                "entry {}: the manifest gives it digest {}",
                e.path,
                e.sha256
            );
        }
    }
    let mut expected = m.entries.iter();
    for entry in entries {
        let mut entry = entry.with_context(|| format!("reading {}", from.display()))?;
        let path = entry.path()?.to_string_lossy().into_owned();
        let Some(want) = expected.next() else {
            bail!("entry {path}: not in the manifest");
        };
        if path != want.path {
            bail!(
                "entry {path}: the manifest lists {} at this place",
                want.path
            );
        }
        let mut bytes = Vec::with_capacity(want.bytes.min(1 << 30) as usize);
        entry
            .read_to_end(&mut bytes)
            .with_context(|| format!("reading entry {path}"))?;
        let actual = sha256_hex(&bytes);
        if bytes.len() as u64 != want.bytes || actual != want.sha256 {
            bail!(
                "entry {path}: {} bytes hashing to {actual}, the manifest says {} bytes hashing to {}",
                bytes.len(),
                want.bytes,
                want.sha256
            );
        }
        each(want, bytes)?;
    }
    if let Some(missing) = expected.next() {
        bail!(
            "entry {}: in the manifest but not in the archive",
            missing.path
        );
    }
    Ok(m)
}

/// Restores `from` into `data_dir`, which must be absent or empty. Every entry is checked
/// before anything is written.
pub fn restore(from: &Path, data_dir: &Path) -> Result<Summary> {
    if data_dir.exists() {
        let mut contents = std::fs::read_dir(data_dir)
            .with_context(|| format!("reading {}", data_dir.display()))?;
        if contents.next().is_some() {
            bail!(
                "refusing to restore into {}: it is not empty",
                data_dir.display()
            );
        }
    }
    read_checked(from, |_, _| Ok(()))?;

    let parent = match data_dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = tempfile::Builder::new()
        .prefix(".firl-restore.")
        .tempdir_in(parent)
        .with_context(|| format!("creating a temp directory in {}", parent.display()))?;
    let mut trees = Vec::new();
    let manifest = {
        let db = sled::Config::new().path(tmp.path().join("db")).open()?;
        let blobs = BlobStore::open(&tmp.path().join("blobs"))?;
        let m = read_checked(from, |e, bytes| {
            match target(&e.path)? {
                Target::Tree(name) => {
                    let records = decode_tree(&e.path, &bytes)?;
                    let tree = db.open_tree(&name)?;
                    trees.push((name, records.len()));
                    for (k, v) in records {
                        tree.insert(k, v)?;
                    }
                }
                Target::Blob(digest) => {
                    blobs.put(&bytes)?;
                    debug_assert_eq!(digest, e.sha256);
                }
            }
            Ok(())
        })?;
        db.flush()?;
        // The restored database is everything acknowledged from here on.
        let count = super::acknowledged_count(&db)?;
        super::witness::reset(tmp.path(), count, "restored from a backup")?;
        m
    };
    let _ = std::fs::remove_dir(data_dir);
    let kept = tmp.keep();
    std::fs::rename(&kept, data_dir).with_context(|| {
        format!(
            "moving the restored directory {} to {}",
            kept.display(),
            data_dir.display()
        )
    })?;
    std::fs::File::open(parent)?.sync_all()?;
    Ok(summary(&manifest, trees))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tree_dumps_round_trip_and_odd_names_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let db = sled::Config::new()
            .temporary(true)
            .path(dir.path())
            .open()
            .unwrap();
        let t = db.open_tree("skills").unwrap();
        t.insert(b"a\x00b", vec![0u8; 70_000]).unwrap();
        t.insert(b"", b"empty key").unwrap();
        let entries = t
            .iter()
            .map(|kv| {
                let (k, v) = kv.unwrap();
                (k.to_vec(), v.to_vec())
            })
            .collect();
        let (bytes, n) = encode_tree(entries).unwrap();
        assert_eq!(n, 2);
        let back = decode_tree("db/skills", &bytes).unwrap();
        assert_eq!(back[0], (Vec::new(), b"empty key".to_vec()));
        assert_eq!(back[1], (b"a\x00b".to_vec(), vec![0u8; 70_000]));
        let err = decode_tree("db/skills", &bytes[..bytes.len() - 1]).unwrap_err();
        assert!(err.to_string().contains("db/skills: truncated"), "{err}");
        assert!(tree_path(b"../x").is_err());
        assert!(target("blobs/../../etc").is_err());
        assert!(target("db/__sled__default").is_ok());
    }
}
