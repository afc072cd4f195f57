//! Blobs in etcd: a blob's bytes as chunks under `<prefix>/chunks/<sha256>/<index>`, then a
//! manifest under `<prefix>/blobs/<sha256>`, written only after every chunk is. A blob exists
//! once its manifest does, so a write cut short (a crash, etcd's quota) leaves no blob and
//! the record that would name it is never written (callers store a blob before its record).
//! Reads check the length and the SHA-256, as the file store does.

use super::{EtcdBackend, prefix_end};
use crate::store::kv::BlobState;
use crate::store::kv::StoreError;
use anyhow::{Context, Result, bail};
use etcd_client::{Compare, CompareOp, Txn, TxnOp};
use serde::{Deserialize, Serialize};

/// The largest chunk: 1 MiB, or less when etcd takes smaller requests.
const CHUNK_MAX: usize = 1024 * 1024;

#[derive(Serialize, Deserialize)]
struct Manifest {
    len: u64,
    chunks: u32,
}

fn manifest_key(b: &EtcdBackend, digest: &str) -> Vec<u8> {
    b.under(&format!("blobs/{digest}"))
}

fn chunk_key(b: &EtcdBackend, digest: &str, index: u32) -> Vec<u8> {
    b.under(&format!("chunks/{digest}/{index:08x}"))
}

fn chunk_bytes(b: &EtcdBackend) -> usize {
    // Room for the key and the request's framing.
    CHUNK_MAX.min(b.limits().max_request_bytes - 4096)
}

fn manifest(b: &EtcdBackend, digest: &str) -> Result<Option<Manifest>> {
    let key = manifest_key(b, digest);
    let kvs = b.call(|mut c| {
        let key = key.clone();
        async move { Ok(c.get(key, None).await?.take_kvs()) }
    })?;
    match kvs.first() {
        Some(kv) => Ok(Some(serde_json::from_slice(kv.value()).with_context(
            || format!("blob {digest}: its manifest does not decode"),
        )?)),
        None => Ok(None),
    }
}

/// Stores `bytes`, returning their SHA-256 (hex); idempotent.
pub fn put(b: &EtcdBackend, bytes: &[u8]) -> Result<String> {
    let digest = crate::policy::skill::sha256_hex(bytes);
    let max = b.limits().max_blob_bytes;
    if bytes.len() as u64 > max {
        return Err(StoreError::Exhausted(format!(
            "a blob of {} bytes is larger than the etcd store's max_blob_bytes ({max}): nothing was stored; keep blobs in a shared directory (blobs_dir) for large libraries",
            bytes.len()
        ))
        .into());
    }
    if check(b, &digest)? == BlobState::Good {
        return Ok(digest);
    }
    let size = chunk_bytes(b);
    let mut chunks = 0u32;
    for (i, chunk) in bytes.chunks(size).enumerate() {
        let (key, value) = (chunk_key(b, &digest, i as u32), chunk.to_vec());
        b.call(|mut c| {
            let (key, value) = (key.clone(), value.clone());
            async move {
                c.put(key, value, None).await?;
                Ok(())
            }
        })
        .with_context(|| format!("storing chunk {i} of blob {digest}"))?;
        chunks += 1;
    }
    let record = serde_json::to_vec(&Manifest {
        len: bytes.len() as u64,
        chunks,
    })?;
    let key = manifest_key(b, &digest);
    b.call(|mut c| {
        let (key, record) = (key.clone(), record.clone());
        async move {
            // A manifest another writer stored first names the same bytes.
            let txn = Txn::new()
                .when([Compare::version(key.clone(), CompareOp::Equal, 0)])
                .and_then([TxnOp::put(key, record, None)]);
            c.txn(txn).await?;
            Ok(())
        }
    })
    .with_context(|| format!("storing the manifest of blob {digest}"))?;
    Ok(digest)
}

/// The blob's bytes as its chunks hold them (unchecked), or `None` without a manifest.
fn read(b: &EtcdBackend, digest: &str) -> Result<Option<Vec<u8>>> {
    let Some(m) = manifest(b, digest)? else {
        return Ok(None);
    };
    let mut bytes = Vec::with_capacity(m.len.min(1 << 30) as usize);
    for i in 0..m.chunks {
        let key = chunk_key(b, digest, i);
        let kvs = b.call(|mut c| {
            let key = key.clone();
            async move { Ok(c.get(key, None).await?.take_kvs()) }
        })?;
        match kvs.first() {
            Some(kv) => bytes.extend_from_slice(kv.value()),
            // A lost chunk: the bytes read so far cannot hash to the name.
            None => break,
        }
    }
    Ok(Some(bytes))
}

/// Reads a blob and verifies its digest.
pub fn get(b: &EtcdBackend, digest: &str) -> Result<Vec<u8>> {
    let Some(bytes) = read(b, digest)? else {
        bail!("reading blob {digest}: it is not in etcd");
    };
    let actual = crate::policy::skill::sha256_hex(&bytes);
    if actual != digest {
        bail!("blob {digest} is corrupt (content hashes to {actual})");
    }
    Ok(bytes)
}

pub fn check(b: &EtcdBackend, digest: &str) -> Result<BlobState> {
    Ok(match read(b, digest)? {
        None => BlobState::Missing,
        Some(bytes) => {
            let actual = crate::policy::skill::sha256_hex(&bytes);
            if actual == digest {
                BlobState::Good
            } else {
                BlobState::Corrupt { actual }
            }
        }
    })
}

/// The length its manifest records (`None`: no such blob).
pub fn len(b: &EtcdBackend, digest: &str) -> Result<Option<u64>> {
    Ok(manifest(b, digest)?.map(|m| m.len))
}

/// Every blob's digest and recorded length, in digest order.
pub fn list(b: &EtcdBackend) -> Result<Vec<(String, u64)>> {
    let root = b.under("blobs/");
    let end = prefix_end(&root);
    super::Scan::new(b.clone(), root.clone(), root, end)
        .map(|kv| {
            let (key, value) = kv?;
            let digest = String::from_utf8_lossy(&key).into_owned();
            let m: Manifest = serde_json::from_slice(&value)
                .with_context(|| format!("blob {digest}: its manifest does not decode"))?;
            Ok((digest, m.len))
        })
        .collect()
}

/// Writes cut short (a crash, etcd's quota) or in progress now: the digests that have chunks
/// but no manifest, with how many chunks each. Nothing reads them; a put of the same bytes
/// writes them again and completes the blob.
pub fn unfinished(b: &EtcdBackend) -> Result<Vec<(String, u32)>> {
    let manifests: std::collections::HashSet<String> =
        list(b)?.into_iter().map(|(digest, _)| digest).collect();
    let root = b.under("chunks/");
    let end = prefix_end(&root);
    let mut chunks = std::collections::BTreeMap::<String, u32>::new();
    for kv in super::Scan::keys(b.clone(), root.clone(), root, end) {
        let (key, _) = kv?;
        let key = String::from_utf8_lossy(&key);
        let digest = key.split('/').next().unwrap_or_default();
        if !manifests.contains(digest) {
            *chunks.entry(digest.to_string()).or_default() += 1;
        }
    }
    Ok(chunks.into_iter().collect())
}
